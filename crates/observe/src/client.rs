//! The two queries an observer asks of the rig: the supervisor's stored trials (the results
//! query, which takes its filter as selector parameters rather than a JSON body), and the
//! operator's word on the trial or demonstration running (`blindswitch judge`, the dashboard's
//! buttons).

use std::time::Duration;

use blindswitch_bus::{control, presence, BusError};
use blindswitch_schemas::control::{
    JudgeReply, JudgeRequest, OperatorVerdict, ResultsFilter, TrialRecord, SUPERVISOR_JUDGE, TEACHER_JUDGE,
};
use blindswitch_schemas::keys::{services, Query, RigId};

/// How long the results query waits for the supervisor's answer.
const RESULTS_TIMEOUT: Duration = Duration::from_secs(10);

/// The trials the live supervisor has stored that pass `filter`.
pub async fn query_results(
    session: &zenoh::Session,
    rig: &RigId,
    filter: &ResultsFilter,
) -> Result<Vec<TrialRecord>, BusError> {
    let key = rig.query_key(Query::SupervisorResults);
    let parameters = filter.to_parameters();
    let selector = if parameters.is_empty() { key.clone() } else { format!("{key}?{parameters}") };
    let replies = session
        .get(selector.clone())
        .timeout(RESULTS_TIMEOUT)
        .await
        .map_err(|cause| BusError::Zenoh { what: format!("query {selector}"), cause })?;
    let reply = replies
        .recv_async()
        .await
        .map_err(|_| BusError::NoReply { key: selector.clone(), timeout: RESULTS_TIMEOUT })?;
    match reply.result() {
        Ok(sample) => serde_json::from_slice(&sample.payload().to_bytes())
            .map_err(|cause| BusError::BadBody { key: selector, what: "reply", field: ".".into(), cause }),
        Err(e) => Err(BusError::Refused {
            key: selector,
            reason: String::from_utf8_lossy(&e.payload().to_bytes()).into_owned(),
        }),
    }
}

/// Sends the operator's word to the teacher while one is alive (a demonstration), else to the
/// supervisor (a trial).
pub async fn send_verdict(
    session: &zenoh::Session,
    rig: &RigId,
    verdict: OperatorVerdict,
) -> Result<JudgeReply, BusError> {
    let alive = presence::alive(session, rig, Duration::from_secs(1)).await?;
    let collecting = alive.iter().any(|s| s.as_str() == services::TEACHER);
    let endpoint = if collecting { TEACHER_JUDGE } else { SUPERVISOR_JUDGE };
    control::ask(session, rig, endpoint, &JudgeRequest { verdict }, Duration::from_secs(5)).await
}
