//! `judge`: the operator's word on the trial running on a rig where the supervisor cannot
//! see the lid (`[supervisor] judge = "operator"`, the real rig), or on the demonstration the
//! teacher records there (`collect`, `[teacher] judge = "operator"`): the word goes to the
//! teacher while one is alive, to the supervisor otherwise.

use blindswitch_bus::cli::BusArgs;
use blindswitch_bus::open_session;
use blindswitch_schemas::control::OperatorVerdict;

/// Tell the supervisor (a trial of `eval`) or the teacher (a demonstration of `collect`) what
/// happened on the rig: the bottle is placed, the cap opened, it did not open, or the trial
/// must be aborted.
///
/// `blindswitch eval` prints each trial's prompt ("place trained-a at +7.5 mm, then
/// confirm ..."), `blindswitch collect` each demonstration's ("place trained-a on marker M2
/// ..."); answer it from another terminal (or, in collect's terminal, with one key).
///
/// Examples:
///   blindswitch judge placed        # the bottle is where the prompt said: start the trial
///   blindswitch judge opened        # the cap is open, now
///   blindswitch judge not-opened    # it will not open: a failure, now
///   blindswitch judge abort         # store the trial as aborted
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct JudgeArgs {
    /// What happened.
    #[arg(value_enum)]
    verdict: Verdict,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Verdict {
    Placed,
    Opened,
    NotOpened,
    Abort,
}

pub async fn judge(bus: &BusArgs, args: JudgeArgs) -> anyhow::Result<()> {
    let verdict = match args.verdict {
        Verdict::Placed => OperatorVerdict::Placed,
        Verdict::Opened => OperatorVerdict::Opened,
        Verdict::NotOpened => OperatorVerdict::NotOpened,
        Verdict::Abort => OperatorVerdict::Abort,
    };
    let profile = bus.profile()?;
    let session = open_session(&profile, "judge").await?;
    let reply = blindswitch_observe::client::send_verdict(&session, &profile.rig, verdict).await;
    let _ = session.close().await;
    let reply = reply?;
    println!("{}: {}", reply.trial_id, reply.message);
    Ok(())
}
