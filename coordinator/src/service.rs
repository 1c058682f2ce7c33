//! The gRPC services: every request validated, book errors mapped to gRPC codes.

use std::io::Write;
use std::sync::Arc;

use h2r_proto::v1 as pb;
use h2r_proto::v1::admin_server::Admin;
use h2r_proto::v1::worker_server::Worker;
use h2r_storage::campaign::CampaignSpec;
use h2r_storage::record::Observations;
use h2r_storage::shard::SMALL_SHARD_BYTES;
use sha2::{Digest, Sha256};
use tokio_stream::StreamExt;
use tonic::{Request, Response, Status, Streaming};

use crate::book::{Book, BookError, Completion};
use crate::metrics::Metrics;

/// Most bytes of campaign specs in one `ListCampaigns` reply: far below any client's limit.
const LIST_REPLY_BYTES: usize = 1 << 20;

/// The coordinator's gRPC service over its book.
pub struct Service {
    pub book: Arc<Book>,
    pub metrics: Arc<Metrics>,
    pub heartbeat_seconds: u32,
}

fn status_of(e: BookError) -> Status {
    match e {
        BookError::Invalid(m) => Status::invalid_argument(m),
        BookError::NotFound(m) => Status::not_found(m),
        BookError::Conflict(m) => Status::already_exists(m),
        BookError::Refused(m) => Status::failed_precondition(m),
        BookError::Storage { message, full: true } => Status::resource_exhausted(message),
        BookError::Storage { message, full: false } => Status::unavailable(message),
        BookError::Db(e) => status_of(BookError::from_db("the index", e)),
        other => {
            tracing::error!("internal error: {other}");
            Status::internal(other.to_string())
        }
    }
}

fn require(cond: bool, msg: impl Into<String>) -> Result<(), Status> {
    if cond { Ok(()) } else { Err(Status::invalid_argument(msg)) }
}

fn check_lease_id(id: &str) -> Result<(), Status> {
    require(
        id.len() == 32 && id.chars().all(|c| c.is_ascii_hexdigit()),
        format!("lease_id '{id}': expected 32 hex digits"),
    )
}

fn spec_from(p: Option<pb::CampaignSpec>) -> Result<CampaignSpec, Status> {
    let p = p.ok_or_else(|| Status::invalid_argument("spec: missing"))?;
    let spec = CampaignSpec {
        name: p.name,
        preset: p.preset,
        planner: p.planner,
        planner_params: if p.planner_params.is_empty() { "{}".into() } else { p.planner_params },
        seed_start: p.seed_start,
        seed_end: p.seed_end,
        unit_size: p.unit_size,
        observations: match p.observations.as_str() {
            "" => Observations::default(),
            o => Observations::parse(o).ok_or_else(|| {
                Status::invalid_argument(format!("spec.observations '{o}': expected compact or full"))
            })?,
        },
    };
    // The one check the CLI and `index rebuild` apply too.
    spec.validate().map_err(|m| Status::invalid_argument(format!("spec: {m}")))?;
    Ok(spec)
}

pub fn spec_to(s: &CampaignSpec) -> pb::CampaignSpec {
    pb::CampaignSpec {
        name: s.name.clone(),
        preset: s.preset.clone(),
        planner: s.planner.clone(),
        planner_params: s.planner_params.clone(),
        seed_start: s.seed_start,
        seed_end: s.seed_end,
        unit_size: s.unit_size,
        observations: s.observations.name().into(),
    }
}

#[tonic::async_trait]
impl Worker for Service {
    async fn register(
        &self,
        req: Request<pb::RegisterRequest>,
    ) -> Result<Response<pb::RegisterResponse>, Status> {
        let r = req.into_inner();
        require(!r.hostname.is_empty() && r.hostname.len() <= 255, "hostname: must be 1 to 255 characters")?;
        require((1..=4096).contains(&r.threads), format!("threads {}: must be 1 to 4096", r.threads))?;
        let worker_id = self.book.register(&r.hostname, r.threads, &r.version).await.map_err(status_of)?;
        tracing::info!(worker = %worker_id, host = %r.hostname, threads = r.threads, "worker registered");
        Ok(Response::new(pb::RegisterResponse { worker_id, heartbeat_seconds: self.heartbeat_seconds }))
    }

    async fn acquire(
        &self,
        req: Request<pb::AcquireRequest>,
    ) -> Result<Response<pb::AcquireResponse>, Status> {
        let r = req.into_inner();
        require(!r.worker_id.is_empty(), "worker_id: missing (register first)")?;
        require((1..=64).contains(&r.max_units), format!("max_units {}: must be 1 to 64", r.max_units))?;
        let (leases, drained) = self.book.acquire(&r.worker_id, r.max_units).await.map_err(status_of)?;
        let leases = leases
            .into_iter()
            .map(|l| {
                let seeds = l.spec.unit_seeds(l.unit);
                tracing::debug!(worker = %r.worker_id, campaign = %l.spec.name, unit = l.unit, "leased");
                let (store_url, upload_key) = match &self.book.shard_store {
                    Some(s) => (s.url().to_string(), crate::book::upload_key(&l.lease_id)),
                    None => Default::default(),
                };
                pb::Lease {
                    lease_id: l.lease_id.clone(),
                    campaign: l.spec.name.clone(),
                    unit: l.unit,
                    seed_start: seeds.start,
                    seed_end: seeds.end,
                    preset: l.spec.preset.clone(),
                    planner: l.spec.planner.clone(),
                    planner_params: l.spec.planner_params.clone(),
                    deadline_ms: l.deadline_ms,
                    attempt: l.attempt,
                    campaign_seed_start: l.spec.seed_start,
                    campaign_seed_end: l.spec.seed_end,
                    unit_size: l.spec.unit_size,
                    observations: l.spec.observations.name().into(),
                    store_url,
                    upload_key,
                }
            })
            .collect();
        Ok(Response::new(pb::AcquireResponse { leases, drained }))
    }

    async fn heartbeat(
        &self,
        req: Request<pb::HeartbeatRequest>,
    ) -> Result<Response<pb::HeartbeatResponse>, Status> {
        let r = req.into_inner();
        check_lease_id(&r.lease_id)?;
        let d = self.book.heartbeat(&r.lease_id).await.map_err(status_of)?;
        Ok(Response::new(pb::HeartbeatResponse { lost: d.is_none(), deadline_ms: d.unwrap_or(0) }))
    }

    async fn complete(
        &self,
        req: Request<Streaming<pb::CompleteChunk>>,
    ) -> Result<Response<pb::CompleteResponse>, Status> {
        let mut stream = req.into_inner();
        let first =
            stream.next().await.ok_or_else(|| Status::invalid_argument("empty completion stream"))??;
        let Some(pb::complete_chunk::Part::Header(h)) = first.part else {
            return Err(Status::invalid_argument("the first CompleteChunk must be the header"));
        };
        check_lease_id(&h.lease_id)?;
        require(
            h.sha256.len() == 64 && h.sha256.chars().all(|c| c.is_ascii_hexdigit()),
            "sha256: expected 64 hex digits",
        )?;
        // Stored as `index verify` computes it: lower case.
        let mut h = h;
        h.sha256.make_ascii_lowercase();
        require(h.bytes > 0 && h.bytes <= 8 << 30, format!("bytes {}: must be 1 byte to 8 GiB", h.bytes))?;
        // Fails early for an unknown lease, before any bytes are stored.
        self.book.lease_unit(&h.lease_id).await.map_err(status_of)?;
        if !h.object_key.is_empty() {
            return self.complete_object(&h, &mut stream).await;
        }
        // `incoming/` is made at start (`clean_up`), not per upload: a create_dir_all here would
        // cost a mkdir and a stat in every cycle.
        let incoming = self.book.index.data_dir().join(crate::INCOMING_DIR);
        // The file name is the coordinator's own; nothing from the client becomes a path.
        let path = incoming.join(format!("{}-{:016x}.partial", h.lease_id, rand::random::<u64>()));
        let result = self.receive(&mut stream, &h, &path).await;
        let out = match result {
            Ok(kept) => {
                self.book.complete_received(&h.lease_id, &path, &h.sha256, kept).await.map_err(status_of)
            }
            Err(e) => Err(e),
        };
        if let Err(s) = &out
            && matches!(s.code(), tonic::Code::ResourceExhausted | tonic::Code::Unavailable)
        {
            tracing::error!(lease = %h.lease_id, "shard not stored: {}", s.message());
        }
        // An accepted shard was moved into place; anything else leaves its upload here. (An
        // unlink of the moved name would still take the directory's lock, which every upload's
        // create needs.)
        if !matches!(out, Ok(Completion::Accepted { .. })) {
            let _ = std::fs::remove_file(&path);
        }
        self.answer(&h, out?)
    }

    async fn fail(&self, req: Request<pb::FailRequest>) -> Result<Response<pb::FailResponse>, Status> {
        let r = req.into_inner();
        check_lease_id(&r.lease_id)?;
        let error: String = r.error.chars().take(4000).collect();
        let parked = self.book.fail(&r.lease_id, &error).await.map_err(status_of)?;
        self.metrics.failures.inc();
        tracing::warn!(lease = %r.lease_id, parked, error = %error, "unit failed");
        Ok(Response::new(pb::FailResponse { parked }))
    }
}

impl Service {
    /// A completion naming the object its worker uploaded (nothing follows the header).
    async fn complete_object(
        &self,
        h: &pb::CompleteHeader,
        stream: &mut Streaming<pb::CompleteChunk>,
    ) -> Result<Response<pb::CompleteResponse>, Status> {
        require(
            h.object_key == crate::book::upload_key(&h.lease_id),
            format!(
                "object_key '{}': this lease uploads to '{}'",
                h.object_key,
                crate::book::upload_key(&h.lease_id)
            ),
        )?;
        if stream.next().await.is_some() {
            return Err(Status::invalid_argument("a completion naming an object carries no data chunks"));
        }
        let out = self.book.complete_object(&h.lease_id, &h.sha256, h.bytes, &h.e_tag, &h.md5).await;
        // Only an accepted upload was placed; a refused or duplicate one is of no use (one the
        // store could not be asked about stays for the retry).
        if let (Some(store), Ok(Completion::Duplicate) | Err(BookError::Invalid(_))) =
            (&self.book.shard_store, &out)
        {
            let _ = store.delete(&h.object_key).await;
        }
        self.answer(h, out.map_err(status_of)?)
    }

    fn answer(
        &self,
        h: &pb::CompleteHeader,
        c: Completion,
    ) -> Result<Response<pb::CompleteResponse>, Status> {
        match c {
            Completion::Accepted { shard } => {
                self.metrics.completions.inc();
                self.metrics.intake_bytes.inc_by(h.bytes);
                tracing::info!(lease = %h.lease_id, %shard, bytes = h.bytes, "unit done");
                Ok(Response::new(pb::CompleteResponse { result: "accepted".into(), shard }))
            }
            Completion::Duplicate => {
                self.metrics.duplicates.inc();
                tracing::info!(lease = %h.lease_id, "duplicate completion dropped");
                Ok(Response::new(pb::CompleteResponse { result: "duplicate".into(), shard: String::new() }))
            }
        }
    }

    /// Streams the shard's bytes to `path`, checking size and checksum; returns the bytes of a
    /// small shard (under `SMALL_SHARD_BYTES`: most shards of small units, not a 32-seed unit's),
    /// so that the check need not read them back.
    async fn receive(
        &self,
        stream: &mut Streaming<pb::CompleteChunk>,
        h: &pb::CompleteHeader,
        path: &std::path::Path,
    ) -> Result<Option<Vec<u8>>, Status> {
        // Not the sender's fault: RESOURCE_EXHAUSTED (ENOSPC) or UNAVAILABLE, and in `status`.
        let io = |e: std::io::Error| {
            let full = crate::book::is_disk_full(&e);
            let e = BookError::storage(&format!("receiving the shard into {}", path.display()), &e, full);
            self.book.storage_failed(&e);
            status_of(e)
        };
        let file = std::fs::File::create(path).or_else(|e| {
            // `incoming/` removed under a running coordinator: made again.
            if e.kind() != std::io::ErrorKind::NotFound {
                return Err(e);
            }
            std::fs::create_dir_all(path.parent().unwrap_or(path))?;
            std::fs::File::create(path)
        });
        let mut f = std::io::BufWriter::new(file.map_err(io)?);
        let mut hasher = Sha256::new();
        let mut n = 0u64;
        let mut kept = (h.bytes < SMALL_SHARD_BYTES).then(|| Vec::with_capacity(h.bytes as usize));
        while let Some(chunk) = stream.next().await {
            match chunk?.part {
                Some(pb::complete_chunk::Part::Data(d)) => {
                    n += d.len() as u64;
                    require(n <= h.bytes, format!("more than the announced {} bytes", h.bytes))?;
                    hasher.update(&d);
                    f.write_all(&d).map_err(io)?;
                    if let Some(k) = kept.as_mut() {
                        k.extend_from_slice(&d);
                    }
                }
                _ => return Err(Status::invalid_argument("only data chunks may follow the header")),
            }
        }
        require(n == h.bytes, format!("received {n} bytes, the header announced {}", h.bytes))?;
        let got = hex::encode(hasher.finalize());
        require(
            got == h.sha256,
            format!("checksum mismatch: header {}, received bytes hash to {got}", h.sha256),
        )?;
        // The book syncs it to disk, once it has checked what it holds.
        f.into_inner().map_err(|e| io(e.into_error()))?;
        Ok(kept)
    }
}

#[tonic::async_trait]
impl Admin for Service {
    async fn create_campaign(
        &self,
        req: Request<pb::CreateCampaignRequest>,
    ) -> Result<Response<pb::CreateCampaignResponse>, Status> {
        let spec = spec_from(req.into_inner().spec)?;
        let created = self.book.create_campaign(&spec).await.map_err(status_of)?;
        tracing::info!(campaign = %spec.name, seeds = spec.seeds(), units = spec.units(), created, "campaign");
        Ok(Response::new(pb::CreateCampaignResponse { created }))
    }

    async fn list_campaigns(
        &self,
        req: Request<pb::ListCampaignsRequest>,
    ) -> Result<Response<pb::ListCampaignsResponse>, Status> {
        let r = req.into_inner();
        let size = match r.page_size {
            0 => 100,
            n => n.min(1000) as usize,
        };
        let after = if r.page_token.is_empty() {
            0
        } else {
            r.page_token.parse::<i64>().map_err(|_| {
                Status::invalid_argument(format!(
                    "page_token '{}': not one this coordinator gave",
                    r.page_token
                ))
            })?
        };
        let (list, next) = self.book.list(after, size, LIST_REPLY_BYTES).await.map_err(status_of)?;
        Ok(Response::new(pb::ListCampaignsResponse {
            campaigns: list.iter().map(|(s, _)| spec_to(s)).collect(),
            states: list.into_iter().map(|(_, st)| st).collect(),
            next_page_token: next.map(|n| n.to_string()).unwrap_or_default(),
        }))
    }

    async fn delete_campaign(
        &self,
        req: Request<pb::DeleteCampaignRequest>,
    ) -> Result<Response<pb::DeleteCampaignResponse>, Status> {
        let r = req.into_inner();
        require(!r.name.is_empty(), "name: missing")?;
        let (shards, episodes) = self.book.delete(&r.name, r.purge).await.map_err(status_of)?;
        tracing::info!(campaign = %r.name, shards, episodes, "campaign deleted");
        Ok(Response::new(pb::DeleteCampaignResponse { shards_removed: shards, episodes_removed: episodes }))
    }

    async fn retry_campaign(
        &self,
        req: Request<pb::RetryCampaignRequest>,
    ) -> Result<Response<pb::RetryCampaignResponse>, Status> {
        let name = req.into_inner().name;
        require(!name.is_empty(), "name: missing")?;
        let n = self.book.retry(&name).await.map_err(status_of)?;
        tracing::info!(campaign = %name, units = n, "parked units re-queued");
        Ok(Response::new(pb::RetryCampaignResponse { units_requeued: n }))
    }

    async fn cancel_campaign(
        &self,
        req: Request<pb::CancelCampaignRequest>,
    ) -> Result<Response<pb::CancelCampaignResponse>, Status> {
        let name = req.into_inner().name;
        require(!name.is_empty(), "name: missing")?;
        self.book.cancel(&name).await.map_err(status_of)?;
        Ok(Response::new(pb::CancelCampaignResponse {}))
    }

    async fn query_episodes(
        &self,
        req: Request<pb::QueryEpisodesRequest>,
    ) -> Result<Response<pb::QueryEpisodesResponse>, Status> {
        Ok(Response::new(crate::dataset::query(&self.book, req.into_inner()).await?))
    }

    async fn dataset_stats(
        &self,
        req: Request<pb::DatasetStatsRequest>,
    ) -> Result<Response<pb::DatasetStatsResponse>, Status> {
        Ok(Response::new(crate::dataset::stats(&self.book, req.into_inner()).await?))
    }

    async fn status(&self, req: Request<pb::StatusRequest>) -> Result<Response<pb::StatusResponse>, Status> {
        let c = req.into_inner().campaign;
        let list = self.book.status(if c.is_empty() { None } else { Some(&c) }).await.map_err(status_of)?;
        let counts = |c: &crate::book::Counts| pb::Counts {
            total: c.total,
            pending: c.pending,
            leased: c.leased,
            done: c.done,
            parked: c.parked,
        };
        Ok(Response::new(pb::StatusResponse {
            warnings: self.book.warnings(),
            campaigns: list
                .iter()
                .map(|s| pb::CampaignStatus {
                    name: s.name.clone(),
                    state: s.state.clone(),
                    seeds: Some(counts(&s.seeds)),
                    units: Some(counts(&s.units)),
                    seeds_per_second: s.seeds_per_second,
                    eta_s: s.eta_s,
                    parked: s
                        .parked
                        .iter()
                        .map(|p| pb::ParkedUnit {
                            unit: p.unit,
                            seed_start: p.seeds.start,
                            seed_end: p.seeds.end,
                            attempts: p.attempts,
                            error: p.error.clone(),
                        })
                        .collect(),
                    lease_expiries: s.lease_expiries,
                })
                .collect(),
        }))
    }
}
