//! `spout-server`: the Spout HTTP job service. See docs/service.md.

use anyhow::Context;
use clap::Parser;

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,sqlx=warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let config = spout_server::Config::parse();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async {
        let server = spout_server::start(config)
            .await
            .context("starting spout-server")?;
        // One machine-readable line on stdout (logs go to stderr).
        println!("spout-server listening on {}", server.url());
        spout_server::shutdown_signal().await;
        server.shutdown().await;
        anyhow::Ok(())
    })
}
