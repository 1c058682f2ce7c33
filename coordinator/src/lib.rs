//! h2r's coordinator: campaigns split into units of seeds, leased to workers over gRPC; shards
//! taken in, checked and indexed in the same transaction that marks their unit done.

pub mod book;
pub mod dataset;
mod http;
mod metrics;
pub mod service;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use h2r_proto::v1::admin_server::AdminServer;
use h2r_proto::v1::worker_server::WorkerServer;
use h2r_proto::{FILE_DESCRIPTOR_SET, MAX_MESSAGE_BYTES};
use h2r_storage::index::Index;
use tokio::net::TcpListener;
use tonic::{Request, Status};

pub use book::Book;

/// Uploads in progress, under the data directory.
pub const INCOMING_DIR: &str = "incoming";
pub use metrics::Metrics;
pub use service::Service;

#[derive(Clone, Debug)]
pub struct Config {
    pub data: PathBuf,
    /// Every RPC must carry `authorization: Bearer TOKEN` when set.
    pub token: Option<String>,
    pub lease: Duration,
    /// The dashboard, its JSON API and the Prometheus metrics served here when set.
    pub http: Option<SocketAddr>,
    /// TLS (rustls): the server's certificate chain and private key, PEM.
    pub tls: Option<(Vec<u8>, Vec<u8>)>,
    /// The object store shards are kept in (`s3://BUCKET/PREFIX`); `None`: `DIR/shards`.
    pub store: Option<String>,
    /// Return every lease to the queue at start: for `h2r generate`, whose workers live and
    /// die with the coordinator, so leases found at start belong to no one.
    pub reclaim_leases: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Index(#[from] h2r_storage::index::IndexError),
    #[error("{0}")]
    Io(String),
    #[error("gRPC server: {0}")]
    Transport(#[from] tonic::transport::Error),
}

/// Removes what a crash can leave: partial uploads, and unit shards that were moved into place
/// but never committed to the index (never acknowledged to their worker). Makes `incoming/`,
/// where uploads are written while they arrive.
async fn clean_up(index: &Index) -> Result<(), ServeError> {
    let incoming = index.data_dir().join(INCOMING_DIR);
    if let Ok(entries) = std::fs::read_dir(&incoming) {
        for e in entries.flatten() {
            let _ = std::fs::remove_file(e.path());
        }
    }
    std::fs::create_dir_all(&incoming).map_err(|e| ServeError::Io(format!("{}: {e}", incoming.display())))?;
    let indexed: std::collections::HashSet<String> =
        sqlx::query_scalar::<_, String>("SELECT path FROM shards")
            .fetch_all(index.pool())
            .await
            .map_err(|e| ServeError::Io(format!("{}: {e}", index.file().display())))?
            .into_iter()
            .collect();
    let shards = index.data_dir().join(h2r_storage::index::SHARD_DIR);
    for campaign in std::fs::read_dir(&shards).into_iter().flatten().flatten() {
        if !campaign.path().is_dir() {
            continue;
        }
        for f in std::fs::read_dir(campaign.path()).into_iter().flatten().flatten() {
            let rel = h2r_storage::index::relative_path(index.data_dir(), &f.path());
            let name = f.file_name().to_string_lossy().into_owned();
            if name.starts_with("unit-") && name.ends_with(".mcap") && !indexed.contains(&rel) {
                tracing::warn!(shard = %rel, "removing a shard that was never committed");
                let _ = std::fs::remove_file(f.path());
            }
        }
    }
    Ok(())
}

/// The `--store` URL as a store: `None` for the data directory's own (`file://DIR/shards`).
fn open_store(config: &Config) -> Result<Option<h2r_storage::store::Store>, ServeError> {
    let Some(url) = &config.store else { return Ok(None) };
    if let Some(path) = url.strip_prefix("file://") {
        let own = config.data.join(h2r_storage::index::SHARD_DIR);
        let same =
            std::fs::canonicalize(path).ok().is_some_and(|p| std::fs::canonicalize(&own).ok() == Some(p));
        if same || std::path::Path::new(path) == own {
            return Ok(None);
        }
        return Err(ServeError::Io(format!(
            "--store {url}: a file:// store must be the data directory's own ({}); put other directories \
             behind an S3-compatible server",
            own.display()
        )));
    }
    h2r_storage::store::Store::open(url).map(Some).map_err(|e| ServeError::Io(format!("--store: {e}")))
}

fn check_token(expected: &Option<String>, req: &Request<()>) -> Result<(), Status> {
    let Some(t) = expected else { return Ok(()) };
    let got = req.metadata().get("authorization").and_then(|v| v.to_str().ok());
    match got {
        Some(_) if bearer_matches(t, got) => Ok(()),
        Some(_) => Err(Status::unauthenticated("bad bearer token")),
        None => Err(Status::unauthenticated(
            "this coordinator needs `authorization: Bearer TOKEN` (--token-file)",
        )),
    }
}

/// Whether an `authorization` value is `Bearer TOKEN` with the expected token (compared in
/// constant time); gRPC and the HTTP API both check it so.
pub(crate) fn bearer_matches(expected: &str, authorization: Option<&str>) -> bool {
    authorization
        .and_then(|v| v.strip_prefix("Bearer "))
        .is_some_and(|g| constant_time_eq(g.as_bytes(), expected.as_bytes()))
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The accepted connections, with Nagle's algorithm off: a completion is a few small HTTP/2
/// frames, and with it on each waited for the peer's delayed ACK (13 ms per completion, 70
/// cycles per second for one worker, against tonic's own listener, which sets `TCP_NODELAY`).
fn incoming(
    listener: TcpListener,
) -> impl tokio_stream::Stream<Item = std::io::Result<tokio::net::TcpStream>> {
    use tokio_stream::StreamExt;
    tokio_stream::wrappers::TcpListenerStream::new(listener).map(|s| {
        let s = s?;
        s.set_nodelay(true)?;
        Ok(s)
    })
}

/// Serves on `listener` until `shutdown` resolves.
pub async fn serve(
    config: Config,
    listener: TcpListener,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    // One owner per data directory, for as long as this serves: a second coordinator's clean-up
    // would delete this one's uploads.
    let _owner = h2r_storage::index::DataLock::acquire(&config.data, "coordinator")?;
    let index = Index::open_for_service(&config.data).await?;
    clean_up(&index).await?;
    let lease_ms = config.lease.as_millis() as i64;
    if config.reclaim_leases {
        sqlx::query(
            "UPDATE units SET state = 'pending', lease_id = NULL, deadline_ms = NULL WHERE state = 'leased'",
        )
        .execute(index.pool())
        .await
        .map_err(|e| ServeError::Io(format!("{}: {e}", index.file().display())))?;
    }
    let shard_store = open_store(&config)?;
    let book =
        Arc::new(Book::open(index, lease_ms, shard_store).await.map_err(|e| ServeError::Io(e.to_string()))?);
    if book.shard_store.is_some() {
        // What a crash or a killed worker left in `incoming/`, now and every lease term.
        let b = book.clone();
        tokio::spawn(async move {
            loop {
                if let Err(e) = b.sweep_uploads().await {
                    tracing::warn!("sweeping uploads: {e}");
                }
                tokio::time::sleep(std::time::Duration::from_millis(b.lease_ms as u64)).await;
            }
        });
    }
    let metrics = Arc::new(Metrics::default());
    let heartbeat_seconds = (config.lease.as_secs() / 4).max(1) as u32;
    let svc = || Service { book: book.clone(), metrics: metrics.clone(), heartbeat_seconds };
    if let Some(addr) = config.http {
        let l = TcpListener::bind(addr).await.map_err(|e| ServeError::Io(format!("--http {addr}: {e}")))?;
        tokio::spawn(http::serve(l, book.clone(), metrics.clone(), config.token.clone()));
    }
    let (health, health_svc) = tonic_health::server::health_reporter();
    health.set_serving::<WorkerServer<Service>>().await;
    health.set_serving::<AdminServer<Service>>().await;
    // Both reflection versions: grpcurl speaks v1, the Python client (grpcio-reflection) and
    // many tools still v1alpha.
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection_v1 = reflection().build_v1().map_err(|e| ServeError::Io(format!("reflection: {e}")))?;
    let reflection_v1alpha =
        reflection().build_v1alpha().map_err(|e| ServeError::Io(format!("reflection: {e}")))?;
    let t1 = config.token.clone();
    let t2 = config.token.clone();
    let t3 = config.token.clone();
    let t4 = config.token.clone();
    let t5 = config.token.clone();
    let worker = WorkerServer::new(svc())
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let admin = AdminServer::new(svc()).max_decoding_message_size(MAX_MESSAGE_BYTES);
    tracing::info!(addr = ?listener.local_addr().ok(), data = %config.data.display(), "coordinator serving");
    // Flow-control windows for uploads across machines: with HTTP/2's 64 KiB default, an
    // upload moves at most 64 KiB per round trip (6.5 MB/s at 10 ms), and a 32-seed unit's
    // shard is some 20-50 MB. 2 MiB per stream allows 200 MB/s at 10 ms; a connection (one
    // worker) buffers at most 4 MiB unread. (hyper's adaptive window would do it too, at the
    // price of its pings: 5 % more CPU per lease cycle.)
    let mut server = tonic::transport::Server::builder()
        .initial_stream_window_size(2 << 20)
        .initial_connection_window_size(4 << 20);
    if let Some((cert, key)) = &config.tls {
        let identity = tonic::transport::Identity::from_pem(cert, key);
        server = server.tls_config(tonic::transport::ServerTlsConfig::new().identity(identity))?;
    }
    server
        .add_service(tonic::service::interceptor::InterceptedService::new(worker, move |r: Request<()>| {
            check_token(&t1, &r).map(|_| r)
        }))
        .add_service(tonic::service::interceptor::InterceptedService::new(admin, move |r: Request<()>| {
            check_token(&t2, &r).map(|_| r)
        }))
        .add_service(tonic::service::interceptor::InterceptedService::new(
            health_svc,
            move |r: Request<()>| check_token(&t3, &r).map(|_| r),
        ))
        .add_service(tonic::service::interceptor::InterceptedService::new(
            reflection_v1,
            move |r: Request<()>| check_token(&t4, &r).map(|_| r),
        ))
        .add_service(tonic::service::interceptor::InterceptedService::new(
            reflection_v1alpha,
            move |r: Request<()>| check_token(&t5, &r).map(|_| r),
        ))
        .serve_with_incoming_shutdown(incoming(listener), shutdown)
        .await?;
    // Leases handed out since the last commit, written before the process goes.
    book.flush().await.map_err(|e| ServeError::Io(format!("{}: {e}", config.data.display())))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn accepted_connections_have_nagle_off() {
        use tokio_stream::StreamExt;
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let client = tokio::net::TcpStream::connect(addr);
        let mut accepted = Box::pin(incoming(listener));
        let (_client, server) = tokio::join!(client, accepted.next());
        assert!(server.unwrap().unwrap().nodelay().unwrap());
    }
}
