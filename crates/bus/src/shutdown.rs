//! Graceful shutdown on SIGINT and SIGTERM.

use tokio_util::sync::CancellationToken;

/// A token that is cancelled on the first SIGINT or SIGTERM. Every service of a process
/// watches a child of it and closes its files and sessions before returning.
pub fn on_signals() -> CancellationToken {
    let token = CancellationToken::new();
    let cancel = token.clone();
    tokio::spawn(async move {
        wait_for_signal().await;
        tracing::info!("shutdown requested");
        cancel.cancel();
    });
    token
}

/// Cancels `token` after `limit` of wall time (for commands run `--for` a while).
pub fn cancel_after(token: &CancellationToken, limit: std::time::Duration) {
    let token = token.clone();
    tokio::spawn(async move {
        tokio::time::sleep(limit).await;
        token.cancel();
    });
}

async fn wait_for_signal() {
    use tokio::signal::unix::{signal, SignalKind};
    let (Ok(mut term), Ok(mut int)) = (signal(SignalKind::terminate()), signal(SignalKind::interrupt()))
    else {
        tracing::warn!("cannot install signal handlers; stop with SIGKILL");
        std::future::pending::<()>().await;
        return;
    };
    tokio::select! {
        _ = term.recv() => {}
        _ = int.recv() => {}
    }
}
