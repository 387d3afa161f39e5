//! `judge`: the operator's word on the trial running on a rig where the supervisor cannot
//! see the lid (`[supervisor] judge = "operator"`, the real rig), or on the demonstration the
//! teacher records there (`collect`, `[teacher] judge = "operator"`): the word goes to the
//! teacher while one is alive, to the supervisor otherwise.

use std::time::Duration;

use blindswitch_bus::cli::BusArgs;
use blindswitch_bus::{control, open_session, presence};
use blindswitch_schemas::control::{
    JudgeReply, JudgeRequest, OperatorVerdict, SUPERVISOR_JUDGE, TEACHER_JUDGE,
};
use blindswitch_schemas::keys::{RigId, ServiceName};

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
    let reply = send(&session, &profile.rig, verdict).await;
    let _ = session.close().await;
    let reply = reply?;
    println!("{}: {}", reply.trial_id, reply.message);
    Ok(())
}

/// Sends the operator's word to the teacher while one is alive (a demonstration), else to the
/// supervisor (a trial); the dashboard's buttons send it here too.
pub(crate) async fn send(
    session: &zenoh::Session,
    rig: &RigId,
    verdict: OperatorVerdict,
) -> anyhow::Result<JudgeReply> {
    let teacher = ServiceName::new(blindswitch_teacher::SERVICE)?;
    let collecting = presence::alive(session, rig, Duration::from_secs(1)).await?.contains(&teacher);
    let endpoint = if collecting { TEACHER_JUDGE } else { SUPERVISOR_JUDGE };
    Ok(control::ask(session, rig, endpoint, &JudgeRequest { verdict }, Duration::from_secs(5)).await?)
}
