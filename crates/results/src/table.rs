//! The paper's Table I from stored trials: per model, complete and partial success on the
//! trained and the untrained bottles.

use std::collections::BTreeMap;

use blindswitch_schemas::control::{Outcome, TrialRecord};

/// Counts of one model on one object set.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Cell {
    /// Trials with an outcome (aborted ones excluded).
    pub trials: usize,
    /// Complete successes.
    pub complete: usize,
    /// Cap opened (complete + partial): the paper's partial-success column.
    pub opened: usize,
    /// Aborted attempts (not in `trials`).
    pub aborted: usize,
}

impl Cell {
    /// `84.4% (27/32)`.
    pub fn rate(n: usize, of: usize) -> String {
        if of == 0 {
            "-".to_owned()
        } else {
            format!("{:.1}% ({n}/{of})", 100.0 * n as f64 / of as f64)
        }
    }
}

/// One row: a model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Row {
    /// Variant (`I`..`IV`).
    pub variant: String,
    /// Model name.
    pub model_name: String,
    /// Model id.
    pub model_id: String,
    /// Per object set.
    pub sets: BTreeMap<String, Cell>,
}

/// One trial of a protocol, whichever attempt at it: model id, protocol, object set, bottle,
/// position (in units of 10 um) and repetition, in the order the outcome map sorts by.
type TrialKey = (String, String, String, String, i64, u32);

fn trial_key(r: &TrialRecord) -> TrialKey {
    (
        r.model_id.clone(),
        r.protocol.clone(),
        r.object_set.clone(),
        r.object.clone(),
        (r.position_m * 1e5).round() as i64,
        r.repetition,
    )
}

/// The table: the newest outcome of each trial (per protocol, model, bottle, position and
/// repetition) counts once.
pub fn table(records: &[TrialRecord]) -> Vec<Row> {
    let mut latest: BTreeMap<TrialKey, &TrialRecord> = BTreeMap::new();
    let mut aborted: BTreeMap<(String, String), usize> = BTreeMap::new();
    for r in records {
        if r.outcome == Outcome::Aborted {
            *aborted.entry((r.model_id.clone(), r.object_set.clone())).or_default() += 1;
            continue;
        }
        latest.insert(trial_key(r), r);
    }
    let mut rows: BTreeMap<String, Row> = BTreeMap::new();
    for r in latest.values() {
        let row = rows.entry(r.model_id.clone()).or_insert_with(|| Row {
            variant: r.variant.clone(),
            model_name: r.model_name.clone(),
            model_id: r.model_id.clone(),
            sets: BTreeMap::new(),
        });
        let cell = row.sets.entry(r.object_set.clone()).or_default();
        cell.trials += 1;
        cell.complete += usize::from(r.outcome == Outcome::Complete);
        cell.opened += usize::from(r.outcome.opened());
    }
    for ((model, set), n) in aborted {
        if let Some(row) = rows.get_mut(&model) {
            row.sets.entry(set).or_default().aborted += n;
        }
    }
    let order = |v: &str| ["I", "II", "III", "IV"].iter().position(|x| *x == v).unwrap_or(9);
    let mut out: Vec<Row> = rows.into_values().collect();
    out.sort_by(|a, b| order(&a.variant).cmp(&order(&b.variant)).then(a.model_name.cmp(&b.model_name)));
    out
}

/// The paper's Table I (real robot), per variant: trained complete, trained opened,
/// untrained complete, untrained opened, as (successes, trials).
pub fn paper(variant: &str) -> Option<[(usize, usize); 4]> {
    Some(match variant {
        "I" => [(27, 32), (32, 32), (24, 36), (34, 36)],
        "II" => [(25, 32), (28, 32), (23, 36), (26, 36)],
        "III" => [(20, 32), (31, 32), (13, 36), (29, 36)],
        "IV" => [(20, 32), (26, 32), (13, 36), (25, 36)],
        _ => return None,
    })
}

impl Row {
    /// Trained complete, trained opened, untrained complete, untrained opened, as
    /// `84.4% (27/32)`.
    pub fn rates(&self) -> [String; 4] {
        columns(&self.sets).map(|(n, of)| Cell::rate(n, of))
    }
}

impl Cell {
    fn add(&mut self, other: &Cell) {
        self.trials += other.trials;
        self.complete += other.complete;
        self.opened += other.opened;
        self.aborted += other.aborted;
    }
}

/// The four columns of Table I as (successes, trials): trained complete, trained opened,
/// untrained complete, untrained opened.
fn columns(sets: &BTreeMap<String, Cell>) -> [(usize, usize); 4] {
    let c = |set: &str| sets.get(set).copied().unwrap_or_default();
    let (t, u) = (c("trained"), c("untrained"));
    [(t.complete, t.trials), (t.opened, t.trials), (u.complete, u.trials), (u.opened, u.trials)]
}

fn fraction((n, of): (usize, usize)) -> Option<f64> {
    (of > 0).then(|| n as f64 / of as f64)
}

/// The Wilson score interval of `n` successes in `of` trials at 95% (z = 1.96): unlike the
/// normal approximation it stays inside 0..1 and is not empty at 0 or `of` successes.
pub fn wilson_95(n: usize, of: usize) -> Option<(f64, f64)> {
    if of == 0 {
        return None;
    }
    let (z, k, m) = (1.959_963_984_540_054_f64, n as f64, of as f64);
    let p = k / m;
    let centre = (p + z * z / (2.0 * m)) / (1.0 + z * z / m);
    let half = z / (1.0 + z * z / m) * (p * (1.0 - p) / m + z * z / (4.0 * m * m)).sqrt();
    Some(((centre - half).max(0.0), (centre + half).min(1.0)))
}

/// Fisher's exact test, one-sided: the chance that the first group's successes are at least
/// `a` if both groups had the same success rate (the margins of the 2x2 table held fixed,
/// the hypergeometric tail). Small: the first group's rate is higher beyond chance.
pub fn fisher_greater(a: usize, a_trials: usize, b: usize, b_trials: usize) -> f64 {
    let n = a_trials + b_trials;
    let successes = a + b;
    let ln_fact: Vec<f64> = std::iter::once(0.0)
        .chain((1..=n).scan(0.0, |acc, i| {
            *acc += (i as f64).ln();
            Some(*acc)
        }))
        .collect();
    let ln_choose = |n: usize, k: usize| ln_fact[n] - ln_fact[k] - ln_fact[n - k];
    let total = ln_choose(n, successes);
    let top = successes.min(a_trials);
    (a..=top)
        .filter(|&x| successes - x <= b_trials)
        .map(|x| (ln_choose(a_trials, x) + ln_choose(b_trials, successes - x) - total).exp())
        .sum::<f64>()
        .min(1.0)
}

/// How each row's model is named in a table: its name, or its id where two models share a
/// name (the seeds of one training config did before `train --seed` named them for the seed).
fn labels(rows: &[Row]) -> Vec<&str> {
    rows.iter()
        .map(|r| {
            let shared = rows.iter().filter(|o| o.model_name == r.model_name).count() > 1;
            if shared {
                r.model_id.as_str()
            } else {
                r.model_name.as_str()
            }
        })
        .collect()
}

/// One variant over every model of it in the table (its training seeds, in a seed study):
/// the counts summed, and the lowest and highest rate that one of its models reached.
#[derive(Debug, Clone, PartialEq)]
pub struct Pooled {
    /// Variant (`I`..`IV`).
    pub variant: String,
    /// The models pooled, as the table names them (by id where two share a name).
    pub models: Vec<String>,
    /// Per object set, summed over the models.
    pub sets: BTreeMap<String, Cell>,
    /// Per column of Table I (trained complete, trained opened, untrained complete,
    /// untrained opened): the lowest and the highest rate of one model; None without trials.
    pub spread: [Option<(f64, f64)>; 4],
}

impl Pooled {
    /// Each column as `87.5% (56/64) [77.2-93.5] 81.2-93.8`: the pooled rate, its 95% Wilson
    /// interval over the pooled trials, and the range of one model's.
    pub fn cells(&self) -> [String; 4] {
        let counts = columns(&self.sets);
        std::array::from_fn(|col| {
            let (n, of) = counts[col];
            let mut cell = Cell::rate(n, of);
            if let Some((lo, hi)) = wilson_95(n, of) {
                cell.push_str(&format!(" [{:.1}-{:.1}]", 100.0 * lo, 100.0 * hi));
            }
            if let Some((lo, hi)) = self.spread[col].filter(|(lo, hi)| lo < hi) {
                cell.push_str(&format!(" {:.1}-{:.1}", 100.0 * lo, 100.0 * hi));
            }
            cell
        })
    }

    /// The pooled (successes, trials) of each column of Table I.
    pub fn counts(&self) -> [(usize, usize); 4] {
        columns(&self.sets)
    }
}

/// The table's models grouped by variant, in the table's order of variants. One seed moves a
/// variant by more than the paper's gaps between variants (docs/seeds.md), so the paper's
/// claims are judged on these.
pub fn pooled(rows: &[Row]) -> Vec<Pooled> {
    let mut out: Vec<Pooled> = Vec::new();
    for (r, label) in rows.iter().zip(labels(rows)) {
        let at = match out.iter().position(|p| p.variant == r.variant) {
            Some(at) => at,
            None => {
                out.push(Pooled {
                    variant: r.variant.clone(),
                    models: Vec::new(),
                    sets: BTreeMap::new(),
                    spread: [None; 4],
                });
                out.len() - 1
            }
        };
        let p = &mut out[at];
        p.models.push(label.to_owned());
        for (set, cell) in &r.sets {
            p.sets.entry(set.clone()).or_default().add(cell);
        }
        for (spread, f) in p.spread.iter_mut().zip(columns(&r.sets).map(fraction)) {
            if let Some(f) = f {
                *spread = Some(spread.map_or((f, f), |(lo, hi)| (lo.min(f), hi.max(f))));
            }
        }
    }
    out
}

/// Table I as text, with the paper's figures beside each variant.
pub fn render(rows: &[Row]) -> String {
    let paper = |v: &str| {
        paper(v).map_or(String::new(), |p| {
            let pct = |(n, of): (usize, usize)| 100.0 * n as f64 / of as f64;
            format!("{:.1} / {:.1} | {:.1} / {:.1}", pct(p[0]), pct(p[1]), pct(p[2]), pct(p[3]))
        })
    };
    let names = labels(rows);
    // Ids are longer than names: the column fits the longest.
    let w = names.iter().map(|n| n.len()).max().unwrap_or(0).max(14);
    let mut s = String::new();
    s.push_str(&format!(
        "{:<8} {:<w$} {:<17} {:<17} {:<17} {:<17} {}\n",
        "variant",
        "model",
        "trained complete",
        "trained partial",
        "untrained compl.",
        "untrained partial",
        "paper % (trained c/p | untrained c/p)"
    ));
    for (r, label) in rows.iter().zip(&names) {
        let [tc, to, uc, uo] = r.rates();
        s.push_str(&format!(
            "{:<8} {:<w$} {tc:<17} {to:<17} {uc:<17} {uo:<17} {}\n",
            r.variant,
            label,
            paper(&r.variant)
        ));
        let ab = r.sets.values().map(|c| c.aborted).sum::<usize>();
        if ab > 0 {
            s.push_str(&format!(
                "{:<8} ({ab} aborted attempts not counted; `blindswitch results --list` shows them)\n",
                ""
            ));
        }
    }
    let pools = pooled(rows);
    if pools.iter().any(|p| p.models.len() > 1) {
        s.push_str("per variant, over its models ([95% interval] lowest-highest of one model):\n");
        let cells: Vec<[String; 4]> = pools.iter().map(Pooled::cells).collect();
        // A pooled cell with its interval and spread is longer than a model's: the columns fit
        // the longest, two spaces apart.
        let cw = cells.iter().flatten().map(String::len).max().unwrap_or(0) + 2;
        for (p, cells) in pools.iter().zip(&cells) {
            s.push_str(&format!(
                "{:<8} {:<w$} {}\n",
                p.variant,
                format!("{} models", p.models.len()),
                cells.iter().map(|c| format!("{c:<cw$}")).collect::<String>().trim_end()
            ));
        }
    }
    s.push_str("partial = cap opened (complete + partial), as in the paper's Table I\n");
    s
}

/// Table I as a Markdown document: the counts, the paper's beside them, and whether the
/// paper's two claims hold (the constraint raises complete success: II over IV and I over
/// III; attention raises opening: III over IV and I over II). `generated` says when.
pub fn render_markdown(rows: &[Row], generated: &str) -> String {
    let mut s = format!(
        "# Table I in simulation\n\nGenerated {generated} by `blindswitch results --markdown` from the \
         results database. Complete: the cap opened and the hand came to rest; opened: complete or \
         partial (the paper's partial-success column). Paper: real robot, Funabashi et al. (arXiv \
         2503.07757).\n\n| variant | model | trained complete | trained opened | untrained complete \
         | untrained opened | paper trained c / o | paper untrained c / o |\n|---|---|---|---|---|---|---|---|\n"
    );
    for (r, label) in rows.iter().zip(labels(rows)) {
        let p = paper(&r.variant).map_or(["-".to_owned(), "-".to_owned()], |p| {
            [
                format!("{} / {}", Cell::rate(p[0].0, p[0].1), Cell::rate(p[1].0, p[1].1)),
                format!("{} / {}", Cell::rate(p[2].0, p[2].1), Cell::rate(p[3].0, p[3].1)),
            ]
        });
        let [tc, to, uc, uo] = r.rates();
        s.push_str(&format!(
            "| {} | {} | {tc} | {to} | {uc} | {uo} | {} | {} |\n",
            r.variant, label, p[0], p[1]
        ));
    }
    let pools = pooled(rows);
    let several = pools.iter().any(|p| p.models.len() > 1);
    if several {
        s.push_str(
            "\n## Per variant, over its models\n\nEach variant's models (its training seeds) \
             pooled: the summed counts, in brackets the 95% Wilson interval over the pooled \
             trials (it treats every trial as independent, so it is narrower than the spread \
             between seeds), then the lowest and highest rate of one model. The claims below \
             are judged on these.\n\n| variant | models | trained complete | \
             trained opened | untrained complete | untrained opened |\n|---|---|---|---|---|---|\n",
        );
        for p in &pools {
            let cells = p.cells();
            s.push_str(&format!("| {} | {} | {} |\n", p.variant, p.models.join(", "), cells.join(" | ")));
        }
    }
    let column = |v: &str, col: usize| {
        pools.iter().find(|p| p.variant == v).and_then(|p| Some((p.counts()[col], p.spread[col]?)))
    };
    let claims = [
        ("the constraint raises complete success", "II", "IV", false),
        ("the constraint raises complete success", "I", "III", false),
        ("attention raises opening", "III", "IV", true),
        ("attention raises opening", "I", "II", true),
    ];
    s.push_str(
        "\nA claim holds where the first variant's pooled rate is higher and Fisher's exact test \
         (one-sided, on the pooled trials) gives p < 0.05.\n\n| claim | comparison | trained | \
         untrained |\n|---|---|---|---|\n",
    );
    for (claim, a, b, opened) in claims {
        let cmp = |trained: bool| {
            // The column of Table I, in `columns`' order.
            let col = match (trained, opened) {
                (true, false) => 0,
                (true, true) => 1,
                (false, false) => 2,
                (false, true) => 3,
            };
            match (column(a, col), column(b, col)) {
                (Some(((xn, xof), (a_lo, _))), Some(((yn, yof), (_, b_hi)))) if xof > 0 && yof > 0 => {
                    let (x, y) = (xn as f64 / xof as f64, yn as f64 / yof as f64);
                    let p = fisher_greater(xn, xof, yn, yof);
                    let verdict = if x <= y {
                        "does not hold"
                    } else if p >= 0.05 {
                        "not significant"
                    } else if a_lo > b_hi {
                        "holds"
                    } else {
                        // Significant pooled, but some model of the second variant did as
                        // well as some model of the first.
                        "holds pooled, within the seeds' spread"
                    };
                    let p = if p < 0.001 { "p < 0.001".to_owned() } else { format!("p = {p:.3}") };
                    format!("{verdict} ({:.1}% vs {:.1}%, {p})", 100.0 * x, 100.0 * y)
                }
                _ => "-".to_owned(),
            }
        };
        s.push_str(&format!("| {claim} | {a} over {b} | {} | {} |\n", cmp(true), cmp(false)));
    }
    s
}

/// One letter per outcome in [`render_outcome_map`]: complete, partial (opened, not at rest),
/// failure (not opened), aborted.
pub fn outcome_letter(outcome: Outcome) -> char {
    match outcome {
        Outcome::Complete => 'c',
        Outcome::Partial => 'p',
        Outcome::Failure => 'f',
        Outcome::Aborted => 'a',
    }
}

/// Where each model succeeds: a Markdown table with a row per model and a column per bottle,
/// each cell one letter per trial ([`outcome_letter`]) in the order of the bottle's positions
/// (repetitions of a position next to each other), the positions listed under the table. As
/// in [`table`], the newest outcome of a trial counts; an aborted attempt shows only where the
/// trial has no outcome.
pub fn render_outcome_map(records: &[TrialRecord]) -> String {
    let mut latest: BTreeMap<TrialKey, &TrialRecord> = BTreeMap::new();
    for r in records.iter().filter(|r| r.outcome != Outcome::Aborted) {
        latest.insert(trial_key(r), r);
    }
    for r in records.iter().filter(|r| r.outcome == Outcome::Aborted) {
        latest.entry(trial_key(r)).or_insert(r);
    }
    let rows = table(records);
    // Bottles in the order of their sets (trained first), then by name.
    let mut objects: Vec<(String, String)> =
        latest.values().map(|r| (r.object_set.clone(), r.object.clone())).collect();
    objects.sort();
    objects.dedup();
    let mut s = String::from("| model |");
    for (_, object) in &objects {
        s.push_str(&format!(" {object} |"));
    }
    s.push_str("\n|---|");
    s.push_str(&"---|".repeat(objects.len()));
    s.push('\n');
    // A model with only aborted attempts has no row in `table`; it gets one here after the rest.
    let mut models: Vec<(String, String)> =
        rows.iter().zip(labels(&rows)).map(|(r, l)| (r.model_id.clone(), l.to_owned())).collect();
    for r in latest.values() {
        if !models.iter().any(|(id, _)| *id == r.model_id) {
            models.push((r.model_id.clone(), r.model_name.clone()));
        }
    }
    for (id, label) in &models {
        s.push_str(&format!("| {label} |"));
        for (_, object) in &objects {
            // Key order within a model and bottle: protocol, position, repetition.
            let cell: String = latest
                .iter()
                .filter(|((m, _, _, o, _, _), _)| m == id && o == object)
                .map(|(_, r)| outcome_letter(r.outcome))
                .collect();
            s.push_str(&if cell.is_empty() { " - |".to_owned() } else { format!(" `{cell}` |") });
        }
        s.push('\n');
    }
    s.push_str(
        "\nc complete, p opened but not at rest, f not opened, a aborted; positions in mm, in order:\n",
    );
    for (_, object) in &objects {
        let mut positions: Vec<i64> =
            latest.keys().filter(|(_, _, _, o, _, _)| o == object).map(|(_, _, _, _, p, _)| *p).collect();
        positions.sort_unstable();
        positions.dedup();
        let mm: Vec<String> = positions.iter().map(|p| format!("{:+.1}", *p as f64 / 100.0)).collect();
        s.push_str(&format!("- {object}: {}\n", mm.join(", ")));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::Store;
    use blindswitch_schemas::control::ResultsFilter;

    fn rec(id: &str, set: &str, object: &str, rep: u32, outcome: &str) -> TrialRecord {
        TrialRecord {
            trial_id: id.into(),
            protocol: "paper".into(),
            model_id: "variant-i@abc".into(),
            model_name: "variant-i".into(),
            variant: "I".into(),
            object: object.into(),
            object_set: set.into(),
            position_m: 0.0075,
            repetition: rep,
            seed: 1,
            outcome: outcome.parse().expect("a test outcome"),
            opened_s: None,
            rest_s: None,
            duration_s: 90.0,
            reason: String::new(),
            recording: String::new(),
            software: "test".into(),
            finished_at: String::new(),
            samples: 0,
            samples_lost: 0,
            recording_error: String::new(),
            digest: String::new(),
            deadline_misses: 0,
        }
    }

    #[test]
    fn the_outcome_map_puts_each_trial_at_its_position_and_the_newest_outcome_wins() {
        let at = |id: &str, object: &str, pos_mm: f64, outcome: &str| {
            let mut r = rec(id, "untrained", object, 0, outcome);
            r.position_m = pos_mm / 1e3;
            r
        };
        let mut other = at("o1", "bottle-b", 0.0, "partial");
        other.model_id = "variant-iii@def".into();
        other.model_name = "variant-iii".into();
        other.variant = "III".into();
        let records = vec![
            at("1", "bottle-a", 15.0, "complete"),
            at("2", "bottle-a", -15.0, "failure"),
            at("3", "bottle-a", 0.0, "aborted"),
            at("4", "bottle-b", 0.0, "failure"),
            // The same trial again later: it replaces the failure.
            at("5", "bottle-b", 0.0, "complete"),
            // Aborted where the trial also has an outcome: the outcome shows.
            at("6", "bottle-a", 15.0, "aborted"),
            other,
        ];
        let map = render_outcome_map(&records);
        let lines: Vec<&str> = map.lines().collect();
        assert_eq!(lines[0], "| model | bottle-a | bottle-b |", "{map}");
        assert_eq!(lines[2], "| variant-i | `fac` | `c` |", "{map}");
        assert_eq!(lines[3], "| variant-iii | - | `p` |", "{map}");
        assert!(map.contains("- bottle-a: -15.0, +0.0, +15.0\n"), "{map}");
        assert!(map.contains("- bottle-b: +0.0\n"), "{map}");
    }

    #[test]
    fn a_database_from_before_the_sample_counts_gets_them_when_opened() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("old.sqlite");
        let old = rusqlite::Connection::open(&path).unwrap();
        old.execute_batch(
            "CREATE TABLE trials (trial_id TEXT PRIMARY KEY, trial_key TEXT NOT NULL, protocol TEXT NOT NULL,
             model_id TEXT NOT NULL, model_name TEXT NOT NULL, variant TEXT NOT NULL, object TEXT NOT NULL,
             object_set TEXT NOT NULL, position_m REAL NOT NULL, repetition INTEGER NOT NULL,
             seed INTEGER NOT NULL, outcome TEXT NOT NULL, opened_s REAL, rest_s REAL,
             duration_s REAL NOT NULL, reason TEXT NOT NULL, recording TEXT NOT NULL,
             software TEXT NOT NULL, finished_at TEXT NOT NULL);
             INSERT INTO trials VALUES ('old', 'trained/trained-a/0', 'paper', 'variant-i@abc', 'variant-i',
             'I', 'trained-a', 'trained', 0.0, 0, 1, 'complete', 3.0, 4.0, 9.0, '', '', 'old', '');",
        )
        .unwrap();
        drop(old);
        let store = Store::open(&path).unwrap();
        let rows = store.query(&ResultsFilter::default()).unwrap();
        assert_eq!((rows.len(), rows[0].samples, rows[0].samples_lost), (1, 0, 0), "{rows:?}");
        let mut new = rec("new", "trained", "trained-b", 0, "failure");
        new.samples = 1800;
        store.insert("trained/trained-b/0", &new).unwrap();
        assert_eq!(store.query(&ResultsFilter::default()).unwrap()[1].samples, 1800);
    }

    #[test]
    fn a_trial_the_supervisor_died_in_is_stored_aborted_at_its_next_start_and_a_finished_one_is_not() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.sqlite");
        let store = Store::open(&path).unwrap();
        let mut cut = rec("cut", "trained", "trained-a", 0, "aborted");
        cut.reason = "the supervisor stopped during this trial".into();
        store.begin("rig-a", "trained/trained-a/0", &cut).unwrap();
        // Another rig's supervisor on the same database, in the middle of a trial.
        store
            .begin("rig-b", "trained/trained-c/0", &rec("other", "trained", "trained-c", 0, "aborted"))
            .unwrap();
        let done = rec("done", "trained", "trained-b", 0, "complete");
        store
            .begin("rig-a", "trained/trained-b/0", &rec("done", "trained", "trained-b", 0, "aborted"))
            .unwrap();
        store.insert("trained/trained-b/0", &done).unwrap();
        assert_eq!(
            store.query(&ResultsFilter::default()).unwrap(),
            std::slice::from_ref(&done),
            "a running trial is not a result"
        );
        drop(store);

        // The supervisor died; the next one opens the database and recovers.
        let store = Store::open(&path).unwrap();
        let recovered = store.recover_interrupted("rig-a", "2026-12-17T16:30:00Z").unwrap();
        let mut want = cut;
        want.finished_at = "2026-12-17T16:30:00Z".into();
        assert_eq!(recovered, [want.clone()]);
        assert_eq!(store.query(&ResultsFilter::default()).unwrap(), [done, want]);
        assert!(
            !store.has_outcome("paper", "variant-i@abc", "trained/trained-a/0").unwrap(),
            "retried on resume"
        );
        assert!(store.recover_interrupted("rig-a", "later").unwrap().is_empty(), "recovered once");
        assert_eq!(store.recover_interrupted("rig-b", "later").unwrap().len(), 1, "each rig its own");
    }

    #[test]
    fn a_trial_slot_that_finished_takes_no_second_result_and_an_aborted_one_may_be_retried() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&dir.path().join("r.sqlite")).unwrap();
        let slot = "trained/trained-a/0";
        store.insert(slot, &rec("a", "trained", "trained-a", 0, "aborted")).unwrap();
        store.insert(slot, &rec("a2", "trained", "trained-a", 0, "aborted")).unwrap();
        store.insert(slot, &rec("b", "trained", "trained-a", 0, "complete")).unwrap();
        let refused = store.insert(slot, &rec("b2", "trained", "trained-a", 0, "failure")).unwrap_err();
        assert!(refused.to_string().contains("UNIQUE constraint failed"), "{refused}");
        assert_eq!(store.query(&ResultsFilter::default()).unwrap().len(), 3, "nothing half-written");
    }

    #[test]
    fn fishers_test_and_the_wilson_interval_match_their_textbook_values() {
        // The lady tasting tea: 3 of 4 against 1 of 4, one-sided p = 17/70.
        assert!((fisher_greater(3, 4, 1, 4) - 17.0 / 70.0).abs() < 1e-12);
        // 10 of 10 against 0 of 10: 1 / C(20, 10).
        assert!((fisher_greater(10, 10, 0, 10) - 1.0 / 184_756.0).abs() < 1e-15);
        // The first group no better: p at or near 1.
        assert!(fisher_greater(0, 10, 10, 10) > 0.999_999);
        assert!((fisher_greater(5, 10, 5, 10) - 0.671_859).abs() < 1e-5);
        // Wilson, 95%: 27 of 32 is 68.2-93.1%; 0 of 10 is 0-27.8%.
        let (lo, hi) = wilson_95(27, 32).unwrap();
        assert!((lo - 0.6822).abs() < 1e-3 && (hi - 0.9314).abs() < 1e-3, "{lo} {hi}");
        let (lo, hi) = wilson_95(0, 10).unwrap();
        assert!(lo == 0.0 && (hi - 0.2775).abs() < 1e-3, "{hi}");
        assert!(wilson_95(0, 0).is_none());
    }

    fn row(variant: &str, name: &str, trained: (usize, usize), untrained: (usize, usize)) -> Row {
        // (complete, opened) of 32 trained and 36 untrained trials.
        let cell = |(complete, opened): (usize, usize), trials| Cell { trials, complete, opened, aborted: 0 };
        Row {
            variant: variant.into(),
            model_name: name.into(),
            model_id: format!("{name}@0"),
            sets: [("trained".to_owned(), cell(trained, 32)), ("untrained".to_owned(), cell(untrained, 36))]
                .into_iter()
                .collect(),
        }
    }

    #[test]
    fn the_seeds_of_a_variant_are_pooled_and_the_claims_judged_on_the_pooled_counts() {
        let rows = [
            row("I", "variant-i", (32, 32), (34, 36)),
            row("I", "variant-i-seed1", (30, 30), (28, 32)),
            row("II", "variant-ii", (31, 32), (24, 34)),
            row("II", "variant-ii-seed1", (32, 32), (36, 36)),
            row("III", "variant-iii", (20, 30), (13, 30)),
            row("IV", "variant-iv", (10, 20), (10, 20)),
        ];
        let pools = pooled(&rows);
        assert_eq!(pools.iter().map(|p| p.variant.as_str()).collect::<Vec<_>>(), ["I", "II", "III", "IV"]);
        assert_eq!(pools[0].models, ["variant-i", "variant-i-seed1"]);
        assert_eq!(pools[0].sets["untrained"], Cell { trials: 72, complete: 62, opened: 68, aborted: 0 });
        let (lo, hi) = pools[0].spread[2].unwrap();
        assert!((lo - 28.0 / 36.0).abs() < 1e-12 && (hi - 34.0 / 36.0).abs() < 1e-12, "{lo} {hi}");
        assert_eq!(pools[2].spread[0], Some((20.0 / 32.0, 20.0 / 32.0)), "one model: no spread");

        let md = render_markdown(&rows, "2026-12-18");
        assert!(
            md.contains("(its training seeds) pooled: the summed counts, in brackets the 95% Wilson"),
            "{md}"
        );
        // 62 of 64: Wilson 89.3-99.1%, the seeds 93.8-100%.
        assert!(
            md.contains("| I | variant-i, variant-i-seed1 | 96.9% (62/64) [89.3-99.1] 93.8-100.0 |"),
            "{md}"
        );
        assert!(md.contains("| III | variant-iii | 62.5% (20/32) [45.3-77.1] |"), "{md}");
        // Untrained complete, I over III: pooled 86.1% against 36.1% (Fisher p < 0.001), and
        // I's worst seed (77.8%) beats III: holds.
        assert!(md.contains("| the constraint raises complete success | I over III | holds (96.9% vs 62.5%, p < 0.001) | holds (86.1% vs 36.1%, p < 0.001) |"), "{md}");
        // Trained opened, I over II: 96.9% pooled against 100%: does not hold.
        assert!(
            md.contains(
                "| attention raises opening | I over II | does not hold (96.9% vs 100.0%, p = 1.000) |"
            ),
            "{md}"
        );
        // A case inside the spread: II pooled just under I, its best seed above I's worst.
        let mut spread = rows.to_vec();
        spread[3] = row("II", "variant-ii-seed1", (32, 32), (30, 32));
        let md = render_markdown(&spread, "2026-12-18");
        // I untrained opened 68/72 = 94.4% (88.9-100); II 66/72 = 91.7% (88.9-94.4): ahead,
        // but 2 trials in 72 is chance (one-sided Fisher p = 0.37).
        assert!(md.contains("| attention raises opening | I over II | does not hold (96.9% vs 100.0%, p = 1.000) | not significant (94.4% vs 91.7%, p = 0."), "{md}");
        // Significant pooled, but one seed of the second variant as good as one of the first.
        spread.push(row("IV", "variant-iv-seed1", (32, 32), (36, 36)));
        let md = render_markdown(&spread, "2026-12-18");
        assert!(md.contains("| II over IV | holds pooled, within the seeds' spread (98.4% vs 65.6%, p < 0.001) | not significant (75.0% vs 63.9%, p = 0.103) |"), "{md}");
        let text = render(&spread);
        assert!(text.contains("per variant, over its models") && text.contains("2 models"), "{text}");
        // Every pooled cell, interval and spread included, stands apart from the next.
        let pooled_line = text.lines().find(|l| l.starts_with("IV ") && l.contains("2 models")).unwrap();
        assert_eq!(pooled_line.matches('%').count(), 4, "{pooled_line}");
        assert!(
            pooled_line.split("  ").filter(|c| c.contains('%')).count() == 4,
            "cells run together: {pooled_line}"
        );

        // Seeds of one config share its name: the table names them by id.
        let mut same = rows.to_vec();
        same[1].model_name = "variant-i".into();
        let md = render_markdown(&same, "2026-12-18");
        assert!(md.contains("| I | variant-i@0 | 100.0% (32/32) |"), "{md}");
        assert!(md.contains("| I | variant-i@0, variant-i-seed1@0 |"), "{md}");
        assert!(md.contains("| II | variant-ii | 96.9% (31/32) |"), "{md}");

        // One model per variant: no pooled section, the claims as before.
        let single = [rows[0].clone(), rows[2].clone(), rows[4].clone(), rows[5].clone()];
        let md = render_markdown(&single, "2026-12-18");
        assert!(!md.contains("Per variant, over its models"), "{md}");
        assert!(
            md.contains(
                "| the constraint raises complete success | II over IV | holds (96.9% vs 31.2%, p < 0.001) |"
            ),
            "{md}"
        );
    }

    #[test]
    fn the_table_counts_the_newest_outcome_of_each_trial_and_keeps_aborts_apart() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&dir.path().join("r.sqlite")).unwrap();
        let rows = [
            rec("a", "trained", "trained-a", 0, "aborted"),
            rec("b", "trained", "trained-a", 0, "complete"),
            rec("c", "trained", "trained-a", 1, "partial"),
            rec("d", "trained", "trained-b", 0, "failure"),
            rec("e", "untrained", "untrained-e", 0, "complete"),
        ];
        for r in &rows {
            store.insert(&format!("{}/{}/{}", r.object_set, r.object, r.repetition), r).unwrap();
        }
        assert!(store.has_outcome("paper", "variant-i@abc", "trained/trained-a/0").unwrap());
        assert!(!store.has_outcome("paper", "variant-i@abc", "trained/trained-c/0").unwrap());
        let all = store.query(&ResultsFilter::default()).unwrap();
        assert_eq!(all, rows.to_vec(), "stored and read back field for field");
        let only =
            store.query(&ResultsFilter { outcome: Some(Outcome::Complete), ..Default::default() }).unwrap();
        assert_eq!(only.len(), 2);
        let t = table(&all);
        assert_eq!(t.len(), 1);
        let trained = t[0].sets["trained"];
        assert_eq!(trained, Cell { trials: 3, complete: 1, opened: 2, aborted: 1 });
        assert_eq!(t[0].sets["untrained"], Cell { trials: 1, complete: 1, opened: 1, aborted: 0 });
        let text = render(&t);
        assert!(text.contains("33.3% (1/3)") && text.contains("66.7% (2/3)"), "{text}");
        let md = render_markdown(&t, "2026-12-14");
        assert!(
            md.contains("| I | variant-i | 33.3% (1/3) | 66.7% (2/3) | 100.0% (1/1) | 100.0% (1/1) |"),
            "{md}"
        );
        assert!(md.contains("84.4% (27/32) / 100.0% (32/32)"), "{md}");
    }
}
