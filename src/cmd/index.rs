//! `h2r index query|stats|verify|rebuild`: the dataset index of a data directory.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::ValueEnum;
use h2r_storage::index::{Filter, Index, IndexedEpisode, rebuild};

use crate::output::{Format, print_json};

#[derive(clap::Subcommand, Debug)]
pub enum IndexCmd {
    /// Episodes matching filters.
    Query(QueryArgs),
    /// Counts, success rate and success-time histogram by preset and planner.
    Stats(StatsArgs),
    /// Check that every indexed episode is in its shard and every shard's checksum holds.
    Verify(DataArgs),
    /// Rebuild the index from the shards alone.
    Rebuild(DataArgs),
}

#[derive(clap::Args, Debug)]
pub struct DataArgs {
    /// The data directory (index.sqlite and shards/).
    #[arg(long)]
    data: PathBuf,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(clap::Args, Debug, Clone, Default)]
pub struct FilterArgs {
    #[arg(long)]
    campaign: Option<String>,
    /// train, val or test.
    #[arg(long)]
    split: Option<String>,
    /// success, human_contact, object_drop or timeout.
    #[arg(long)]
    status: Option<String>,
    #[arg(long)]
    planner: Option<String>,
    /// Benchmark preset.
    #[arg(long)]
    benchmark: Option<String>,
    /// Object family (box, cylinder, ...).
    #[arg(long)]
    family: Option<String>,
    /// Time to the outcome at least / at most this (seconds).
    #[arg(long)]
    min_time: Option<f64>,
    #[arg(long)]
    max_time: Option<f64>,
}

/// The rows of `data`'s index that `query` (KEY=VALUE,... as `--query` takes it) names, at
/// most `limit`.
pub fn query_rows(data: &Path, query: &str, limit: Option<u64>) -> anyhow::Result<Vec<IndexedEpisode>> {
    let filter = Filter { limit, ..FilterArgs::parse_query(query)?.filter()? };
    let mut rows = super::block_on(async {
        let index = Index::open_existing(data).await?;
        index.query(&filter).await
    })
    .with_context(|| format!("reading the index of {}", data.display()))?;
    localize(data, &mut rows)?;
    Ok(rows)
}

/// Shards in an object store are read from local copies: each row's shard URL becomes the
/// path of its copy in `DIR/cache/` (downloaded once; at most `H2R_SHARD_CACHE_GB`, default
/// 20, kept, the least recently used removed first).
fn localize(data: &Path, rows: &mut [IndexedEpisode]) -> anyhow::Result<()> {
    use h2r_storage::store::{ShardCache, is_url};
    let urls: std::collections::BTreeSet<String> =
        rows.iter().filter(|r| is_url(&r.shard)).map(|r| r.shard.clone()).collect();
    if urls.is_empty() {
        return Ok(());
    }
    let gb: f64 = match std::env::var("H2R_SHARD_CACHE_GB") {
        Ok(v) => v
            .parse()
            .ok()
            .filter(|g: &f64| *g > 0.0)
            .with_context(|| format!("H2R_SHARD_CACHE_GB={v}: expected a positive number"))?,
        Err(_) => 20.0,
    };
    let cache = ShardCache { dir: data.join(h2r_storage::index::CACHE_DIR), limit: (gb * 1e9) as u64 };
    let local = super::block_on(async {
        let mut local = std::collections::HashMap::new();
        for u in &urls {
            local.insert(u.clone(), cache.local(u).await?);
        }
        Ok::<_, h2r_storage::store::StoreError>(local)
    })
    .context("fetching shards from the store")?;
    if let Some(gone) = local.values().find(|p| !p.exists()) {
        bail!(
            "the query's shards do not fit in the shard cache ({} evicted to make room): raise H2R_SHARD_CACHE_GB",
            gone.display()
        );
    }
    for r in rows.iter_mut() {
        if let Some(p) = local.get(&r.shard) {
            r.shard = p.to_string_lossy().into_owned();
        }
    }
    Ok(())
}

impl FilterArgs {
    /// Filters from `KEY=VALUE[,KEY=VALUE...]` with the keys of `h2r index query`'s flags
    /// (campaign, split, status, planner, benchmark, family, min-time, max-time).
    pub fn parse_query(q: &str) -> anyhow::Result<FilterArgs> {
        let mut f = FilterArgs::default();
        for part in q.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let Some((k, v)) = part.split_once('=') else {
                bail!("--query '{q}': '{part}' is not KEY=VALUE");
            };
            let (k, v) = (k.trim(), v.trim().to_string());
            let num = |v: &str| -> anyhow::Result<f64> {
                v.parse().map_err(|_| anyhow::anyhow!("--query '{q}': {k}={v} is not a number"))
            };
            match k {
                "campaign" => f.campaign = Some(v),
                "split" => f.split = Some(v),
                "status" => f.status = Some(v),
                "planner" => f.planner = Some(v),
                "benchmark" => f.benchmark = Some(v),
                "family" => f.family = Some(v),
                "min-time" | "min_time" => f.min_time = Some(num(&v)?),
                "max-time" | "max_time" => f.max_time = Some(num(&v)?),
                _ => bail!(
                    "--query '{q}': unknown key '{k}' (known: campaign, split, status, planner, benchmark, family, \
                     min-time, max-time)"
                ),
            }
        }
        Ok(f)
    }

    pub fn filter(&self) -> anyhow::Result<Filter> {
        if let Some(s) = &self.split
            && !["train", "val", "test"].contains(&s.as_str())
        {
            bail!("--split '{s}': expected train, val or test");
        }
        if let Some(s) = &self.status
            && h2r_sim::rules::Status::parse(s).is_none()
        {
            bail!("--status '{s}': expected success, human_contact, object_drop or timeout");
        }
        for (flag, v) in [("--min-time", self.min_time), ("--max-time", self.max_time)] {
            if let Some(t) = v
                && !(t.is_finite() && t >= 0.0)
            {
                bail!("{flag} {t}: expected a non-negative number of seconds");
            }
        }
        Ok(Filter {
            campaign: self.campaign.clone(),
            split: self.split.clone(),
            status: self.status.clone(),
            planner: self.planner.clone(),
            preset: self.benchmark.clone(),
            family: self.family.clone(),
            min_time: self.min_time,
            max_time: self.max_time,
            limit: None,
        })
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum QueryFormat {
    #[default]
    Table,
    Json,
    Csv,
}

/// Where the index is: a local data directory, or a coordinator's over gRPC.
#[derive(clap::Args, Debug)]
pub struct Source {
    /// The data directory (index.sqlite and shards/).
    #[arg(long, required_unless_present = "coordinator", conflicts_with = "coordinator")]
    data: Option<PathBuf>,
    /// Ask this coordinator's index instead (HOST:PORT, http:// or https://).
    #[arg(long)]
    coordinator: Option<String>,
    #[arg(long, requires = "coordinator")]
    token_file: Option<PathBuf>,
    /// The CA certificate (PEM) that signed the coordinator's, for https:// coordinators.
    #[arg(long, requires = "coordinator")]
    tls_ca: Option<PathBuf>,
}

impl Source {
    async fn admin(&self) -> anyhow::Result<Option<h2r_worker::client::Admin>> {
        match &self.coordinator {
            None => Ok(None),
            Some(c) => Ok(Some(super::service::connect_admin(c, &self.token_file, &self.tls_ca).await?)),
        }
    }

    fn data(&self) -> &std::path::Path {
        self.data.as_deref().expect("clap requires --data without --coordinator")
    }
}

#[derive(clap::Args, Debug)]
pub struct QueryArgs {
    #[command(flatten)]
    source: Source,
    #[command(flatten)]
    filters: FilterArgs,
    #[arg(long)]
    limit: Option<u64>,
    #[arg(long, value_enum, default_value_t)]
    format: QueryFormat,
}

#[derive(clap::Args, Debug)]
pub struct StatsArgs {
    #[command(flatten)]
    source: Source,
    #[command(flatten)]
    filters: FilterArgs,
    /// Also draw the accumulated success rate against time to success, one curve per preset
    /// and planner with S / T / AS, into this SVG file.
    #[arg(long, value_name = "FILE.svg")]
    plot: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

pub fn run(c: IndexCmd) -> anyhow::Result<()> {
    super::block_on(async {
        match c {
            IndexCmd::Query(a) => query(a).await,
            IndexCmd::Stats(a) => stats(a).await,
            IndexCmd::Verify(a) => verify(a).await,
            IndexCmd::Rebuild(a) => rebuild_cmd(a).await,
        }
    })
}

async fn query(a: QueryArgs) -> anyhow::Result<()> {
    let mut f = a.filters.filter()?;
    f.limit = a.limit;
    let rows = match a.source.admin().await? {
        Some(mut admin) => remote_query(&mut admin, &f).await?,
        None => {
            let index = Index::open_existing(a.source.data()).await?;
            let rows = index.query(&f).await?;
            index.close().await;
            rows
        }
    };
    match a.format {
        QueryFormat::Json => print_json(&rows),
        QueryFormat::Csv => write_csv(&rows),
        QueryFormat::Table => {
            print_table(&rows);
            Ok(())
        }
    }
}

/// The query's CSV columns, in this order (a subset of [`IndexedEpisode`]).
#[derive(serde::Serialize)]
struct CsvRow<'a> {
    seed: i64,
    campaign: &'a str,
    split: &'a str,
    planner: &'a str,
    status: &'a str,
    time_s: f64,
    shard: &'a str,
    preset: &'a str,
    object_family: &'a str,
    object_index: i64,
    hand_side: &'a str,
    steps: i64,
}

fn write_csv(rows: &[IndexedEpisode]) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_writer(std::io::stdout().lock());
    for r in rows {
        w.serialize(CsvRow {
            seed: r.seed,
            campaign: &r.campaign,
            split: &r.split,
            planner: &r.planner,
            status: &r.status,
            time_s: r.time_s,
            shard: &r.shard,
            preset: &r.preset,
            object_family: &r.object_family,
            object_index: r.object_index,
            hand_side: &r.hand_side,
            steps: r.steps,
        })?;
    }
    w.flush()?;
    Ok(())
}

fn print_table(rows: &[IndexedEpisode]) {
    let mut table = comfy_table::Table::new();
    table.load_style(comfy_table::presets::NOTHING);
    table.set_header(["seed", "campaign", "split", "planner", "status", "time_s", "family", "shard"]);
    for r in rows {
        table.add_row([
            r.seed.to_string(),
            r.campaign.clone(),
            r.split.clone(),
            r.planner.clone(),
            r.status.clone(),
            format!("{:.3}", r.time_s),
            r.object_family.clone(),
            r.shard.clone(),
        ]);
    }
    for c in [0, 5] {
        if let Some(col) = table.column_mut(c) {
            col.set_cell_alignment(comfy_table::CellAlignment::Right);
        }
    }
    println!("{table}");
    println!("{} episodes", rows.len());
}

/// Every page of a coordinator's `QueryEpisodes`, up to `f.limit` rows.
async fn remote_query(
    admin: &mut h2r_worker::client::Admin,
    f: &Filter,
) -> anyhow::Result<Vec<IndexedEpisode>> {
    use h2r_coordinator::dataset::{MAX_PAGE, episode_from, filter_to};
    let mut rows = Vec::new();
    let mut page_token = String::new();
    loop {
        let left = f.limit.map(|n| n.saturating_sub(rows.len() as u64));
        if left == Some(0) {
            break;
        }
        let page_size = left.map_or(MAX_PAGE, |n| n.min(u64::from(MAX_PAGE)) as u32);
        let req = h2r_proto::v1::QueryEpisodesRequest { filter: Some(filter_to(f)), page_size, page_token };
        let r = admin.query_episodes(req).await.map_err(super::service::rpc)?.into_inner();
        rows.extend(r.episodes.into_iter().map(episode_from));
        if r.next_page_token.is_empty() {
            break;
        }
        page_token = r.next_page_token;
    }
    Ok(rows)
}

async fn stats(a: StatsArgs) -> anyhow::Result<()> {
    let f = a.filters.filter()?;
    if let Some(p) = &a.plot {
        super::plot::check(p)?;
    }
    let st = match a.source.admin().await? {
        Some(mut admin) => {
            let req =
                h2r_proto::v1::DatasetStatsRequest { filter: Some(h2r_coordinator::dataset::filter_to(&f)) };
            h2r_coordinator::dataset::stats_from(
                admin.dataset_stats(req).await.map_err(super::service::rpc)?.into_inner(),
            )
        }
        None => {
            let index = Index::open_existing(a.source.data()).await?;
            let st = index.stats(&f).await?;
            index.close().await;
            st
        }
    };
    if let Some(p) = &a.plot {
        let curves: Vec<super::plot::Curve> = st
            .groups
            .iter()
            .map(|g| {
                let label = super::plot::legend(
                    &format!("{} / {}", g.preset, g.planner),
                    g.success_rate,
                    g.mean_success_time_s,
                );
                super::plot::from_histogram(label, &g.success_time_histogram, g.episodes)
            })
            .collect();
        super::plot::write(p, &curves)?;
    }
    if a.format == Format::Json {
        return print_json(&st);
    }
    println!(
        "{} episodes in {} shards ({} bytes), {} campaigns; success rate {:.2} %",
        st.episodes,
        st.shards,
        st.shard_bytes,
        st.campaigns,
        100.0 * st.success_rate
    );
    for (k, v) in &st.outcomes {
        println!("  {k:<14} {v}");
    }
    for g in &st.groups {
        println!(
            "{} / {}: {} episodes, success {:.2} %, mean time to success {}",
            g.preset,
            g.planner,
            g.episodes,
            100.0 * g.success_rate,
            g.mean_success_time_s.map(|t| format!("{t:.2} s")).unwrap_or_else(|| "-".into())
        );
        let max = g.success_time_histogram.iter().copied().max().unwrap_or(0).max(1);
        for (i, n) in g.success_time_histogram.iter().enumerate() {
            let bar = "#".repeat((40 * n / max) as usize);
            println!("  {i:>2}-{:<2} s {n:>8} {bar}", i + 1);
        }
    }
    Ok(())
}

async fn verify(a: DataArgs) -> anyhow::Result<()> {
    let index = Index::open_existing(&a.data).await?;
    let rep = index.verify().await?;
    index.close().await;
    if a.format == Format::Json {
        print_json(&rep)?;
    } else {
        println!("{} shards, {} episodes, {} bytes checked", rep.shards, rep.episodes, rep.bytes);
        for p in &rep.problems {
            println!("  {}: {}", p.shard, p.what);
        }
        for d in &rep.damaged {
            println!("  {d}: set aside by `index rebuild` as damaged (not indexed)");
        }
    }
    if !rep.problems.is_empty() {
        bail!("{}: {} problems found", a.data.display(), rep.problems.len());
    }
    Ok(())
}

async fn rebuild_cmd(a: DataArgs) -> anyhow::Result<()> {
    if !a.data.is_dir() {
        bail!("--data {}: not a directory", a.data.display());
    }
    let rep = rebuild(&a.data).await?;
    if a.format == Format::Json {
        print_json(&rep)?;
    } else {
        println!("rebuilt: {} campaigns, {} shards, {} episodes", rep.campaigns, rep.shards, rep.episodes);
        for p in &rep.skipped {
            println!("  skipped {}: {}", p.shard, p.what);
        }
        for p in &rep.damaged {
            println!("  damaged {}: {}", p.shard, p.what);
        }
    }
    if !rep.damaged.is_empty() {
        bail!(
            "{}: {} damaged shards set aside in {}/ and not indexed; their units are pending again",
            a.data.display(),
            rep.damaged.len(),
            h2r_storage::index::DAMAGED_DIR
        );
    }
    if !rep.skipped.is_empty() {
        bail!("{}: {} shards could not be indexed", a.data.display(), rep.skipped.len());
    }
    Ok(())
}
