//! The operator's placement prompt, as the teacher puts it on `teacher/events` and as the
//! dashboard reads it back to draw the marker: one format, written and parsed here.

use std::fmt;

/// What a placement prompt asks.
#[derive(Debug, Clone, PartialEq)]
pub struct Placement {
    /// The bottle.
    pub object: String,
    /// The marker's name (`M1`..).
    pub marker: String,
    /// The marker's distance from the index finger, in millimetres.
    pub marker_mm: f64,
    /// The demonstration's place in the collection, from 1 (0: not said).
    pub number: u32,
    /// Demonstrations in the collection (0: not said).
    pub of: u32,
}

const MIDDLE: &str =
    " mm from the index finger), then `blindswitch judge placed` (or `blindswitch judge abort`)";

impl fmt::Display for Placement {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "place {} on marker {} ({:+.1}{MIDDLE}", self.object, self.marker, self.marker_mm)?;
        if self.of > 0 {
            write!(f, "; demonstration {} of {}", self.number, self.of)?;
        }
        Ok(())
    }
}

impl Placement {
    /// Reads a prompt [`Placement`]'s `Display` wrote; `None` for any other text.
    pub fn parse(text: &str) -> Option<Self> {
        let rest = text.strip_prefix("place ")?;
        let (object, rest) = rest.split_once(" on marker ")?;
        let (marker, rest) = rest.split_once(" (")?;
        let (mm, rest) = rest.split_once(MIDDLE)?;
        let (number, of) = match rest.strip_prefix("; demonstration ") {
            Some(n) => {
                let (a, b) = n.split_once(" of ")?;
                (a.parse().ok()?, b.parse().ok()?)
            }
            None if rest.is_empty() => (0, 0),
            None => return None,
        };
        Some(Self { object: object.into(), marker: marker.into(), marker_mm: mm.parse().ok()?, number, of })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_prompt_reads_back_as_what_it_asked_and_other_text_does_not() {
        let p =
            Placement { object: "trained-b".into(), marker: "M4".into(), marker_mm: 65.0, number: 7, of: 40 };
        let text = p.to_string();
        assert!(text.starts_with(
            "place trained-b on marker M4 (+65.0 mm from the index finger), then `blindswitch judge placed`"
        ));
        assert!(text.ends_with("; demonstration 7 of 40"), "{text}");
        assert_eq!(Placement::parse(&text), Some(p.clone()));
        let unnumbered = Placement { number: 0, of: 0, ..p };
        assert_eq!(Placement::parse(&unnumbered.to_string()), Some(unnumbered));
        assert_eq!(Placement::parse("attempt 1: did the cap open?"), None);
        assert_eq!(Placement::parse("place x on marker M1 (abc mm from the index finger), then"), None);
    }
}
