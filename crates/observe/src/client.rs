//! The two queries an observer asks of the rig: the supervisor's stored trials (the results
//! query, which takes its filter as selector parameters rather than a JSON body), and the
//! operator's word on the trial or demonstration running (`blindswitch judge`, the dashboard's
//! buttons).

use std::time::Duration;

use anyhow::{bail, Context as _};
use blindswitch_bus::{control, presence};
use blindswitch_schemas::control::{
    JudgeReply, JudgeRequest, OperatorVerdict, ResultsFilter, TrialRecord, SUPERVISOR_JUDGE, TEACHER_JUDGE,
};
use blindswitch_schemas::keys::{services, Query, RigId, ServiceName};

/// The trials the live supervisor has stored that pass `filter`.
pub async fn query_results(
    session: &zenoh::Session,
    rig: &RigId,
    filter: &ResultsFilter,
) -> anyhow::Result<Vec<TrialRecord>> {
    let key = rig.query_key(Query::SupervisorResults);
    let parameters = filter.to_parameters();
    let selector = if parameters.is_empty() { key.clone() } else { format!("{key}?{parameters}") };
    let replies = session
        .get(selector.clone())
        .timeout(Duration::from_secs(10))
        .await
        .map_err(|e| anyhow::anyhow!("query {selector}: {e}"))?;
    let reply = replies
        .recv_async()
        .await
        .map_err(|_| anyhow::anyhow!("{selector}: no reply (is the supervisor running?)"))?;
    match reply.result() {
        Ok(sample) => Ok(serde_json::from_slice(&sample.payload().to_bytes())
            .with_context(|| format!("{selector}: bad reply"))?),
        Err(e) => bail!("{selector}: {}", String::from_utf8_lossy(&e.payload().to_bytes())),
    }
}

/// Sends the operator's word to the teacher while one is alive (a demonstration), else to the
/// supervisor (a trial).
pub async fn send_verdict(
    session: &zenoh::Session,
    rig: &RigId,
    verdict: OperatorVerdict,
) -> anyhow::Result<JudgeReply> {
    let teacher = ServiceName::new(services::TEACHER)?;
    let collecting = presence::alive(session, rig, Duration::from_secs(1)).await?.contains(&teacher);
    let endpoint = if collecting { TEACHER_JUDGE } else { SUPERVISOR_JUDGE };
    Ok(control::ask(session, rig, endpoint, &JudgeRequest { verdict }, Duration::from_secs(5)).await?)
}
