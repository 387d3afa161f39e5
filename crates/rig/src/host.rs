//! What the host took from this machine while something was measured: the steal time of a
//! virtual machine, from `/proc/stat` (Linux). `eval` and the benchmarks print it beside
//! their figures, since on a shared host the same binary's speed moves with the host's load
//! from one minute to the next, and a figure without it cannot be compared with another.

use std::fmt;

/// Clock ticks per second of `/proc/stat` (`USER_HZ`, fixed at 100 by the kernel's ABI).
const TICKS_PER_S: f64 = 100.0;

/// The CPU time of all cores together so far, in `/proc/stat` clock ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CpuTimes {
    total: u64,
    steal: u64,
}

impl CpuTimes {
    /// Now; None where `/proc/stat` cannot be read or has no aggregate `cpu` line.
    pub fn now() -> Option<CpuTimes> {
        parse(&std::fs::read_to_string("/proc/stat").ok()?)
    }

    /// What the host took of the CPU time since `earlier`; None if no time passed.
    pub fn steal_since(&self, earlier: &CpuTimes) -> Option<Steal> {
        let total = self.total.checked_sub(earlier.total)?;
        let steal = self.steal.checked_sub(earlier.steal)?;
        (total > 0)
            .then(|| Steal { seconds: steal as f64 / TICKS_PER_S, fraction: steal as f64 / total as f64 })
    }
}

/// CPU time the host ran something else while this machine's virtual CPUs wanted to run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Steal {
    /// CPU seconds, all cores together.
    pub seconds: f64,
    /// Of the machine's CPU time (all cores, busy or idle) over the same span.
    pub fraction: f64,
}

impl Steal {
    /// Since `start`, if both ends could be read.
    pub fn since(start: Option<CpuTimes>) -> Option<Steal> {
        CpuTimes::now()?.steal_since(&start?)
    }
}

/// Prints what the host took since `start` below a benchmark's figures: on stdout under a
/// table, on stderr beside JSON (so stdout stays one document). Nothing where it cannot be read.
pub fn report_since(start: Option<CpuTimes>, json: bool) {
    match Steal::since(start) {
        Some(steal) if json => eprintln!("{steal}"),
        Some(steal) => println!("{steal}"),
        None => {}
    }
}

impl fmt::Display for Steal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "the host took {:.1} CPU s ({:.1}% of this machine's CPU time, steal)",
            self.seconds,
            100.0 * self.fraction
        )
    }
}

/// The aggregate line: `cpu user nice system idle iowait irq softirq steal guest guest_nice`
/// (guest time is already counted in user, so the total is the first eight).
fn parse(stat: &str) -> Option<CpuTimes> {
    let line = stat.lines().find(|l| l.split_whitespace().next() == Some("cpu"))?;
    let fields: Vec<u64> = line.split_whitespace().skip(1).map(|v| v.parse().ok()).collect::<Option<_>>()?;
    let steal = *fields.get(7)?;
    Some(CpuTimes { total: fields.iter().take(8).sum(), steal })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_steal_between_two_readings_is_its_share_of_all_cpu_time() {
        let before = parse("cpu  100 0 50 800 0 0 0 50 0 0\ncpu0 50 0 25 400 0 0 0 25 0 0\n").unwrap();
        let after = parse("cpu  200 0 100 1500 0 0 0 200 30 0\nintr 1\n").unwrap();
        let steal = after.steal_since(&before).unwrap();
        // 1000 ticks passed, 150 of them stolen.
        assert_eq!(steal.seconds, 1.5);
        assert!((steal.fraction - 0.15).abs() < 1e-12);
        assert!(steal.to_string().contains("1.5 CPU s (15.0%"), "{steal}");
        assert_eq!(before.steal_since(&before), None, "no time passed");
        assert_eq!(before.steal_since(&after), None, "readings out of order");
    }

    #[test]
    fn a_stat_without_the_aggregate_line_or_the_steal_field_reads_as_nothing() {
        assert_eq!(parse("cpu0 1 2 3 4 5 6 7 8\n"), None);
        assert_eq!(parse("cpu  1 2 3 4\n"), None);
        assert_eq!(parse("cpu  1 2 x 4 5 6 7 8\n"), None);
        assert_eq!(parse(""), None);
    }

    #[test]
    fn this_machine_can_be_read_where_it_is_linux() {
        if cfg!(target_os = "linux") {
            let now = CpuTimes::now().expect("/proc/stat");
            assert!(now.total > 0 && now.steal <= now.total);
        }
    }
}
