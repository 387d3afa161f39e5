//! `supervisor/results/**`: the stored trials, filtered by the selector's parameters
//! (`model`, `variant`, `set`, `outcome`), as a JSON array of `TrialRecord`s.

use std::path::PathBuf;

use tokio_util::sync::CancellationToken;

use blindswitch_results::store::Store;
use blindswitch_schemas::control::ResultsFilter;

/// Answers `supervisor/results/**` from the database until `cancel`.
pub(crate) async fn serve_results(
    session: zenoh::Session,
    selector: String,
    db: PathBuf,
    cancel: CancellationToken,
) -> anyhow::Result<()> {
    let store = Store::open(&db)?;
    let queryable = session
        .declare_queryable(selector.clone())
        .await
        .map_err(|e| anyhow::anyhow!("declare {selector}: {e}"))?;
    loop {
        let query = tokio::select! {
            q = queryable.recv_async() => match q { Ok(q) => q, Err(_) => break },
            _ = cancel.cancelled() => break,
        };
        let p = query.parameters();
        let reply = ResultsFilter::from_parameters(|k| p.get(k).map(str::to_owned))
            .map_err(|e| e.to_string())
            .and_then(|filter| store.query(&filter).map_err(|e| e.to_string()))
            .and_then(|rows| serde_json::to_vec(&rows).map_err(|e| e.to_string()));
        let result = match reply {
            Ok(body) => query.reply(query.key_expr().clone(), body).await,
            Err(e) => {
                query
                    .reply_err(
                        serde_json::to_vec(&blindswitch_schemas::control::ControlError { error: e })
                            .unwrap_or_default(),
                    )
                    .await
            }
        };
        if let Err(e) = result {
            tracing::warn!(error = %e, "could not answer a results query");
        }
    }
    Ok(())
}
