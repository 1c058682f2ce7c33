//! The service commands: `coordinator`, `worker`, `campaign`, `status`.

use std::io::Write;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, bail};
use h2r_proto::v1 as pb;
use serde::Serialize;

use crate::output::{Format, print_json};

/// Reads a bearer token: the file's first line, which must not be empty.
pub fn read_token(path: &Option<PathBuf>) -> anyhow::Result<Option<String>> {
    let Some(p) = path else { return Ok(None) };
    let s = std::fs::read_to_string(p).with_context(|| format!("--token-file {}", p.display()))?;
    let t = s.lines().next().unwrap_or("").trim().to_string();
    if t.is_empty() {
        bail!("--token-file {}: the file is empty", p.display());
    }
    if !t.chars().all(|c| c.is_ascii_graphic()) {
        bail!("--token-file {}: the token must be printable ASCII without spaces", p.display());
    }
    Ok(Some(t))
}

/// `host:port` or a URL; plain addresses get `http://`.
pub fn url(s: &str) -> String {
    if s.contains("://") { s.to_string() } else { format!("http://{s}") }
}

fn target(
    coordinator: &str,
    token: Option<String>,
    ca: &Option<PathBuf>,
) -> anyhow::Result<h2r_worker::client::Target> {
    let ca = ca
        .as_ref()
        .map(|p| std::fs::read(p).with_context(|| format!("--tls-ca {}", p.display())))
        .transpose()?;
    Ok(h2r_worker::client::Target { url: url(coordinator), ca, token })
}

/// Resolves when SIGINT or SIGTERM arrives.
pub async fn signalled() {
    let mut term =
        tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).expect("signal handler");
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term.recv() => {}
    }
}

#[derive(clap::Args, Debug)]
pub struct CoordinatorArgs {
    /// Address to serve gRPC on (port 0: any free port, printed on stdout).
    #[arg(long, default_value = "0.0.0.0:50051")]
    listen: String,
    /// The data directory: index.sqlite and shards/.
    #[arg(long)]
    data: PathBuf,
    /// A file whose first line is the bearer token every RPC must carry.
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// Lease duration; workers heartbeat every quarter of it.
    #[arg(long, default_value_t = 60.0)]
    lease_seconds: f64,
    /// Serve the dashboard (`/`), its JSON API (`/api/v1/`, behind the token) and the
    /// Prometheus metrics (`/metrics`) on this address. `--metrics` is the same flag.
    #[arg(long, alias = "metrics")]
    http: Option<SocketAddr>,
    /// TLS: the server's certificate chain (PEM); needs --tls-key.
    #[arg(long, requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// TLS: the server's private key (PEM).
    #[arg(long, requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Where shards are kept: `file://DIR/shards` (the default) or an S3-compatible bucket,
    /// `s3://BUCKET/PREFIX`, reached with the `AWS_*` variables (`AWS_ENDPOINT`, `AWS_REGION`,
    /// `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`, `AWS_ALLOW_HTTP=true` for plain HTTP).
    /// With a bucket, leases offer workers a direct upload to `PREFIX/incoming/`.
    #[arg(long)]
    store: Option<String>,
}

pub fn coordinator(a: CoordinatorArgs) -> anyhow::Result<()> {
    let token = read_token(&a.token_file)?;
    if !(a.lease_seconds.is_finite() && (1.0..=86400.0).contains(&a.lease_seconds)) {
        bail!("--lease-seconds {}: must be 1 to 86400", a.lease_seconds);
    }
    let addr: SocketAddr =
        a.listen.parse().with_context(|| format!("--listen '{}': expected HOST:PORT", a.listen))?;
    let tls = match (&a.tls_cert, &a.tls_key) {
        (Some(c), Some(k)) => Some((
            std::fs::read(c).with_context(|| format!("--tls-cert {}", c.display()))?,
            std::fs::read(k).with_context(|| format!("--tls-key {}", k.display()))?,
        )),
        _ => None,
    };
    // Refused before it listens (and says so), where another process owns the directory; the
    // server takes the lock for good when it starts.
    drop(
        h2r_storage::index::DataLock::acquire(&a.data, "coordinator")
            .with_context(|| format!("--data {}", a.data.display()))?,
    );
    super::block_on_multi(async move {
        let listener =
            tokio::net::TcpListener::bind(addr).await.with_context(|| format!("--listen {addr}"))?;
        let local = listener.local_addr()?;
        println!("listening {local}");
        std::io::stdout().flush()?;
        let config = h2r_coordinator::Config {
            data: a.data.clone(),
            token,
            lease: Duration::from_secs_f64(a.lease_seconds),
            http: a.http,
            tls,
            store: a.store.clone(),
            reclaim_leases: false,
        };
        h2r_coordinator::serve(config, listener, signalled())
            .await
            .with_context(|| format!("--data {}", a.data.display()))?;
        Ok(())
    })
}

#[derive(clap::Args, Debug)]
pub struct WorkerArgs {
    /// The coordinator: HOST:PORT or http://HOST:PORT.
    #[arg(long)]
    coordinator: String,
    /// Episode threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// The CA certificate (PEM) that signed the coordinator's, for https:// coordinators.
    #[arg(long)]
    tls_ca: Option<PathBuf>,
    /// Where shards wait for upload (default: the system's temporary directory). The worker
    /// works in a directory of its own inside it and removes only that.
    #[arg(long)]
    scratch: Option<PathBuf>,
    /// Exit once every campaign is finished instead of waiting for more.
    #[arg(long)]
    exit_when_drained: bool,
    /// Stream every shard through the coordinator, never uploading to its object store
    /// (default: upload where a lease offers it, with this machine's `AWS_*` credentials,
    /// streaming only if that fails).
    #[arg(long)]
    stream_uploads: bool,
}

pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}

pub fn worker(a: WorkerArgs) -> anyhow::Result<()> {
    let token = read_token(&a.token_file)?;
    let threads = a.threads.unwrap_or_else(cores);
    if threads == 0 {
        bail!("--threads must be at least 1");
    }
    let scratch = a.scratch.unwrap_or_else(std::env::temp_dir);
    let cfg = h2r_worker::WorkerConfig {
        target: target(&a.coordinator, token, &a.tls_ca)?,
        threads,
        scratch: scratch.clone(),
        exit_when_drained: a.exit_when_drained,
        hostname: hostname(),
        stream_uploads: a.stream_uploads,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let rep = super::block_on_multi(async move {
        let s = stop.clone();
        tokio::spawn(async move {
            signalled().await;
            eprintln!("stopping after the unit in hand");
            s.store(true, Ordering::Relaxed);
        });
        h2r_worker::run(cfg, stop).await
    });
    let rep = rep?;
    eprintln!(
        "worker done: {} units, {} seeds, {} duplicates, {} failed; peak memory {:.0} MiB",
        rep.units,
        rep.seeds,
        rep.duplicates,
        rep.failed,
        super::bench_service::rss_mib("VmHWM:")
    );
    Ok(())
}

#[derive(clap::Subcommand, Debug)]
pub enum Campaign {
    /// Queue a campaign (idempotent for the same spec).
    Create(CreateArgs),
    /// Every campaign and its spec.
    List(ClientArgs),
    /// Stop leasing a campaign's units.
    Cancel(CancelArgs),
    /// Re-queue a campaign's parked units with fresh attempts (after mending the cause).
    Retry(CancelArgs),
    /// Remove a campaign (refused while its units are leased).
    Delete(DeleteArgs),
}

#[derive(clap::Args, Debug)]
pub struct DeleteArgs {
    #[command(flatten)]
    client: ClientArgs,
    name: String,
    /// Also delete its indexed shards and episodes (without it, a campaign that has any is kept).
    #[arg(long)]
    purge: bool,
}

#[derive(clap::Args, Debug, Clone)]
pub struct ClientArgs {
    #[arg(long)]
    coordinator: String,
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// The CA certificate (PEM) that signed the coordinator's, for https:// coordinators.
    #[arg(long)]
    tls_ca: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(clap::Args, Debug)]
pub struct CreateArgs {
    #[command(flatten)]
    client: ClientArgs,
    #[arg(long)]
    name: String,
    /// Half-open seed range A..B.
    #[arg(long)]
    seeds: String,
    #[arg(long, default_value = "t0")]
    benchmark: String,
    #[arg(long, default_value = "landmark")]
    planner: String,
    /// The planner's parameters as a JSON object (defaults for missing keys).
    #[arg(long, default_value = "{}")]
    planner_params: String,
    #[arg(long, default_value_t = 32)]
    unit_size: u64,
    /// What shards store of each step's point cloud: `compact` (none; readers re-render each
    /// cloud exactly from the scene and the poses) or `full` (every cloud, for viewers).
    #[arg(long, default_value = "compact", value_parser = super::parse_observations)]
    observations: h2r_storage::record::Observations,
}

#[derive(clap::Args, Debug)]
pub struct CancelArgs {
    #[command(flatten)]
    client: ClientArgs,
    name: String,
}

async fn admin(c: &ClientArgs) -> anyhow::Result<h2r_worker::client::Admin> {
    connect_admin(&c.coordinator, &c.token_file, &c.tls_ca).await
}

/// An Admin client of `coordinator` with the token in `token_file` and the CA in `tls_ca`.
pub async fn connect_admin(
    coordinator: &str,
    token_file: &Option<PathBuf>,
    tls_ca: &Option<PathBuf>,
) -> anyhow::Result<h2r_worker::client::Admin> {
    let token = read_token(token_file)?;
    Ok(h2r_worker::client::admin(&target(coordinator, token, tls_ca)?).await?)
}

pub fn rpc(s: tonic::Status) -> anyhow::Error {
    anyhow::anyhow!("coordinator: {} ({:?})", h2r_worker::client::explain(&s), s.code())
}

pub fn campaign(c: Campaign) -> anyhow::Result<()> {
    super::block_on(async move {
        match c {
            Campaign::Create(a) => campaign_create(a).await,
            Campaign::List(a) => campaign_list(a).await,
            Campaign::Cancel(a) => campaign_cancel(a).await,
            Campaign::Retry(a) => campaign_retry(a).await,
            Campaign::Delete(a) => campaign_delete(a).await,
        }
    })
}

async fn campaign_create(a: CreateArgs) -> anyhow::Result<()> {
    let range = crate::seeds::parse_range(&a.seeds)?;
    let spec = h2r_storage::campaign::CampaignSpec {
        name: a.name.clone(),
        preset: a.benchmark,
        planner: a.planner,
        planner_params: a.planner_params,
        seed_start: range.start,
        seed_end: range.end,
        unit_size: a.unit_size,
        observations: a.observations,
    };
    // The coordinator's own check (preset, seeds, planner and its parameters), refused here in
    // its words before anything is sent.
    spec.validate().map_err(|e| anyhow::anyhow!("campaign create {}: {e}", a.name))?;
    let spec = h2r_coordinator::service::spec_to(&spec);
    let r = admin(&a.client)
        .await?
        .create_campaign(pb::CreateCampaignRequest { spec: Some(spec) })
        .await
        .map_err(rpc)?;
    let created = r.into_inner().created;
    if a.client.format == Format::Json {
        print_json(&serde_json::json!({ "name": a.name, "created": created }))
    } else {
        println!("campaign {}: {}", a.name, if created { "created" } else { "already queued" });
        Ok(())
    }
}

async fn campaign_list(a: ClientArgs) -> anyhow::Result<()> {
    let mut c = admin(&a).await?;
    let (mut campaigns, mut states) = (Vec::new(), Vec::new());
    let mut page_token = String::new();
    loop {
        let r = c
            .list_campaigns(pb::ListCampaignsRequest { page_size: 0, page_token })
            .await
            .map_err(rpc)?
            .into_inner();
        campaigns.extend(r.campaigns);
        states.extend(r.states);
        if r.next_page_token.is_empty() {
            break;
        }
        page_token = r.next_page_token;
    }
    let list: Vec<serde_json::Value> = campaigns
            .iter()
            .zip(&states)
            .map(|(c, s)| {
                serde_json::json!({"name": c.name, "state": s, "benchmark": c.preset, "planner": c.planner,
                    "planner_params": c.planner_params, "seeds": format!("{}..{}", c.seed_start, c.seed_end), "unit_size": c.unit_size})
            })
            .collect();
    if a.format == Format::Json {
        return print_json(&serde_json::json!({ "campaigns": list }));
    }
    for c in &list {
        println!(
            "{} [{}] {} / {} seeds {} unit {}",
            c["name"], c["state"], c["benchmark"], c["planner"], c["seeds"], c["unit_size"]
        );
    }
    Ok(())
}

async fn campaign_cancel(a: CancelArgs) -> anyhow::Result<()> {
    admin(&a.client)
        .await?
        .cancel_campaign(pb::CancelCampaignRequest { name: a.name.clone() })
        .await
        .map_err(rpc)?;
    println!("campaign {}: cancelled", a.name);
    Ok(())
}

async fn campaign_retry(a: CancelArgs) -> anyhow::Result<()> {
    let r = admin(&a.client)
        .await?
        .retry_campaign(pb::RetryCampaignRequest { name: a.name.clone() })
        .await
        .map_err(rpc)?
        .into_inner();
    if a.client.format == Format::Json {
        return print_json(&serde_json::json!({ "name": a.name, "units_requeued": r.units_requeued }));
    }
    println!("campaign {}: {} parked units re-queued", a.name, r.units_requeued);
    Ok(())
}

async fn campaign_delete(a: DeleteArgs) -> anyhow::Result<()> {
    let r = admin(&a.client)
        .await?
        .delete_campaign(pb::DeleteCampaignRequest { name: a.name.clone(), purge: a.purge })
        .await
        .map_err(rpc)?
        .into_inner();
    if a.client.format == Format::Json {
        return print_json(&serde_json::json!({
            "name": a.name, "shards_removed": r.shards_removed, "episodes_removed": r.episodes_removed
        }));
    }
    println!(
        "campaign {}: deleted ({} shards, {} episodes removed)",
        a.name, r.shards_removed, r.episodes_removed
    );
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct StatusArgs {
    #[command(flatten)]
    client: ClientArgs,
    #[arg(long)]
    campaign: Option<String>,
    /// Refresh every 2 seconds until interrupted.
    #[arg(long)]
    watch: bool,
}

#[derive(Serialize)]
pub struct CountsJson {
    pub total: u64,
    pub pending: u64,
    pub leased: u64,
    pub done: u64,
    pub parked: u64,
}

#[derive(Serialize)]
pub struct ParkedJson {
    pub unit: u64,
    pub seeds: String,
    pub attempts: u32,
    pub error: String,
}

#[derive(Serialize)]
pub struct CampaignJson {
    pub name: String,
    pub state: String,
    pub seeds: CountsJson,
    pub units: CountsJson,
    pub seeds_per_second: f64,
    pub eta_s: Option<f64>,
    pub lease_expiries: u64,
    pub parked: Vec<ParkedJson>,
}

#[derive(Serialize)]
pub struct StatusJson {
    pub campaigns: Vec<CampaignJson>,
    /// The coordinator's own problems (its data disk full), while they last.
    pub warnings: Vec<String>,
}

pub fn status_json(r: pb::StatusResponse) -> StatusJson {
    let counts = |c: Option<pb::Counts>| {
        let c = c.unwrap_or_default();
        CountsJson { total: c.total, pending: c.pending, leased: c.leased, done: c.done, parked: c.parked }
    };
    StatusJson {
        warnings: r.warnings,
        campaigns: r
            .campaigns
            .into_iter()
            .map(|c| CampaignJson {
                name: c.name,
                state: c.state,
                seeds: counts(c.seeds),
                units: counts(c.units),
                seeds_per_second: c.seeds_per_second,
                eta_s: (c.eta_s >= 0.0).then_some(c.eta_s),
                lease_expiries: c.lease_expiries,
                parked: c
                    .parked
                    .into_iter()
                    .map(|p| ParkedJson {
                        unit: p.unit,
                        seeds: format!("{}..{}", p.seed_start, p.seed_end),
                        attempts: p.attempts,
                        error: p.error,
                    })
                    .collect(),
            })
            .collect(),
    }
}

pub fn status(a: StatusArgs) -> anyhow::Result<()> {
    super::block_on(async move {
        let mut c = admin(&a.client).await?;
        loop {
            let r = c
                .status(pb::StatusRequest { campaign: a.campaign.clone().unwrap_or_default() })
                .await
                .map_err(rpc)?
                .into_inner();
            let s = status_json(r);
            if a.client.format == Format::Json {
                print_json(&s)?;
            } else {
                for w in &s.warnings {
                    println!("coordinator: {w}");
                }
                for c in &s.campaigns {
                    println!(
                        "{} [{}]: {}/{} seeds done, {} leased, {} pending, {} parked; {:.2} seeds/s, eta {}",
                        c.name,
                        c.state,
                        c.seeds.done,
                        c.seeds.total,
                        c.seeds.leased,
                        c.seeds.pending,
                        c.seeds.parked,
                        c.seeds_per_second,
                        c.eta_s.map(|e| format!("{e:.0} s")).unwrap_or_else(|| "-".into())
                    );
                    for p in &c.parked {
                        println!(
                            "  parked unit {} (seeds {}, {} attempts): {}",
                            p.unit, p.seeds, p.attempts, p.error
                        );
                    }
                }
            }
            if !a.watch {
                return Ok(());
            }
            tokio::time::sleep(Duration::from_secs(2)).await;
        }
    })
}

/// A fresh scratch directory for in-process workers.
pub fn scratch_dir(out: &Path, i: usize) -> PathBuf {
    out.join(".scratch").join(format!("worker-{i}"))
}

/// A coordinator on a free loopback port inside this process (`generate`, `bench lease`), with
/// an admin client connected to it.
pub struct LocalCoordinator {
    pub url: String,
    pub admin: h2r_worker::client::Admin,
    stop: tokio::sync::oneshot::Sender<()>,
    server: tokio::task::JoinHandle<Result<(), h2r_coordinator::ServeError>>,
}

impl LocalCoordinator {
    pub async fn start(data: PathBuf, reclaim_leases: bool) -> anyhow::Result<LocalCoordinator> {
        Self::start_with_http(data, reclaim_leases, None).await
    }

    /// `start`, serving the dashboard, its API and the metrics on `http` too.
    pub async fn start_with_http(
        data: PathBuf,
        reclaim_leases: bool,
        http: Option<SocketAddr>,
    ) -> anyhow::Result<LocalCoordinator> {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let url = format!("http://{}", listener.local_addr()?);
        let config = h2r_coordinator::Config {
            data,
            token: None,
            lease: Duration::from_secs(60),
            http,
            tls: None,
            store: None,
            reclaim_leases,
        };
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(h2r_coordinator::serve(config, listener, async {
            let _ = stopped.await;
        }));
        let target = h2r_worker::client::Target { url: url.clone(), ..Default::default() };
        let admin = loop {
            match h2r_worker::client::admin(&target).await {
                Ok(c) => break c,
                Err(e) if server.is_finished() => bail!("coordinator: {e}"),
                Err(_) => tokio::time::sleep(Duration::from_millis(20)).await,
            }
        };
        Ok(LocalCoordinator { url, admin, stop, server })
    }

    /// Shuts the server down and reports how it ended.
    pub async fn stop(self) -> anyhow::Result<()> {
        let _ = self.stop.send(());
        self.server.await.context("coordinator task")??;
        Ok(())
    }
}
