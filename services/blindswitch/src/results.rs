//! `results`: the paper's Table I (or the trials) from the stored trials, asked of the live
//! supervisor (`blindswitch_observe::client::query_results`) or read from a results database.

use std::path::PathBuf;

use blindswitch_bus::cli::BusArgs;
use blindswitch_results::table;
use blindswitch_schemas::control::{Outcome, ResultsFilter};

/// Print Table I (or the trials) from the live supervisor or a results database.
///
/// Examples:
///   blindswitch results                                 # ask the running supervisor
///   blindswitch results --db results/results.sqlite     # read the file
///   blindswitch results --db results/results.sqlite --variant I --objects untrained --list
///   blindswitch results --db results/results.sqlite --markdown > docs/results.md
///   blindswitch results --db results/stress.sqlite --by-position
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct ResultsArgs {
    /// Read this database instead of asking the supervisor.
    #[arg(long)]
    db: Option<PathBuf>,
    /// Only this model (name or id).
    #[arg(long)]
    model: Option<String>,
    /// Only this variant (I, II, III, IV).
    #[arg(long, value_parser = parse_variant)]
    variant: Option<String>,
    /// Only this object set (trained, untrained).
    #[arg(long = "objects", value_name = "SET", value_parser = ["trained", "untrained"])]
    set: Option<String>,
    /// Only this outcome (complete, partial, failure, aborted).
    #[arg(long)]
    outcome: Option<Outcome>,
    /// List the trials instead of the table.
    #[arg(long)]
    list: bool,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Print Table I as a Markdown document (the paper's figures and claims beside it), as
    /// docs/results.md is made.
    #[arg(long)]
    markdown: bool,
    /// Print each model's outcome at every position of every bottle (one letter per trial:
    /// c complete, p partial, f failure, a aborted), a Markdown table, as docs/stress.md shows.
    #[arg(long, conflicts_with_all = ["list", "json", "markdown"])]
    by_position: bool,
}

/// A variant as the paper names it, in any case.
fn parse_variant(text: &str) -> Result<String, String> {
    let upper = text.to_uppercase();
    match upper.as_str() {
        "I" | "II" | "III" | "IV" => Ok(upper),
        _ => Err(format!("`{text}` is not a variant of the paper (I, II, III, IV)")),
    }
}

pub async fn results(bus: &BusArgs, args: ResultsArgs) -> anyhow::Result<()> {
    let filter = ResultsFilter {
        model: args.model.clone(),
        variant: args.variant.clone(),
        set: args.set.clone(),
        outcome: args.outcome,
    };
    let db = args.db.as_ref();
    let fetch = |filter: ResultsFilter| async move {
        match db {
            Some(db) => {
                if !db.exists() {
                    return Err(anyhow::Error::from(crate::BadArgument(format!(
                        "{}: no such results database",
                        db.display()
                    ))));
                }
                Ok(blindswitch_results::store::Store::open(db)?.query(&filter)?)
            }
            None => {
                let profile = bus.profile()?;
                let session = blindswitch_bus::open_session(&profile, "results").await?;
                Ok(blindswitch_observe::client::query_results(&session, &profile.rig, &filter).await?)
            }
        }
    };
    let rows = fetch(filter).await?;
    if let (true, Some(model)) = (rows.is_empty(), &args.model) {
        // A model that nothing is stored for is a typo more often than a question.
        let all = fetch(ResultsFilter::default()).await?;
        if !all.iter().any(|r| &r.model_name == model || &r.model_id == model) {
            let mut known: Vec<&str> = all.iter().map(|r| r.model_name.as_str()).collect();
            known.sort_unstable();
            known.dedup();
            return Err(crate::BadArgument(format!(
                "--model {model}: no trials of model `{model}` are stored (models with trials: {})",
                if known.is_empty() { "none".to_owned() } else { known.join(", ") }
            ))
            .into());
        }
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else if args.list {
        println!(
            "{:<40} {:<5} {:<12} {:>8} {:>3} {:<9} {:>7} {:>7} {:>7}  reason",
            "trial", "var", "object", "pos mm", "rep", "outcome", "open s", "rest s", "dur s"
        );
        for r in &rows {
            let f = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.1}"));
            println!(
                "{:<40} {:<5} {:<12} {:>8.1} {:>3} {:<9} {:>7} {:>7} {:>7.1}  {}",
                r.trial_id,
                r.variant,
                r.object,
                r.position_m * 1e3,
                r.repetition,
                r.outcome,
                f(r.opened_s),
                f(r.rest_s),
                r.duration_s,
                if r.recording_error.is_empty() {
                    r.reason.clone()
                } else {
                    format!("{} [recording failed: {}]", r.reason, r.recording_error)
                }
            );
        }
    } else if args.by_position {
        print!("{}", table::render_outcome_map(&rows));
    } else if args.markdown {
        let now = humantime::format_rfc3339_seconds(blindswitch_bus::clock::wall_time()).to_string();
        print!("{}", table::render_markdown(&table::table(&rows), &now[..10]));
    } else {
        print!("{}", table::render(&table::table(&rows)));
    }
    Ok(())
}
