//! Shards in an object store: workers upload a unit's shard to `incoming/LEASE.mcap`
//! themselves; the coordinator checks what the store vouches for (the object's size and the
//! MD5 S3 computed of it as it arrived) and reads only the shard's last bytes (its episode
//! table, spec and summaries), then copies it to `shards/CAMPAIGN/unit-N.mcap` inside the
//! store in the round that indexes it. Uploads whose lease is gone are swept.

use h2r_storage::index::SHARD_DIR;
use h2r_storage::store::{Store, StoreError};
use tokio::sync::mpsc;

use super::intake::{Source, check_seeds, check_summaries};
use super::{Book, BookError, Completion, Result, lock};

/// Where workers upload, under the store's prefix.
pub const INCOMING: &str = "incoming";

/// The key a lease's worker uploads its shard to.
pub fn upload_key(lease_id: &str) -> String {
    format!("{INCOMING}/{lease_id}.mcap")
}

/// A unit's shard, relative to the data directory or the store's prefix.
pub fn shard_key(campaign: &str, unit: u64) -> String {
    format!("{SHARD_DIR}/{campaign}/unit-{unit:08}.mcap")
}

/// A store that cannot be reached: not the worker's fault (UNAVAILABLE; it tries again).
fn unavailable(what: &str, e: &StoreError) -> BookError {
    BookError::Storage { message: format!("{what}: {e}"), full: false }
}

/// Puts each accepted shard at its key: a server-side copy of an upload, or a PUT of a shard
/// streamed through the coordinator. All at once.
pub async fn place(store: &Store, placed: &[(Source, String)]) -> Result<()> {
    async fn one(store: &Store, source: &Source, to: &str) -> Result<()> {
        match source {
            Source::Object(from) => store.copy(from, to).await,
            Source::File(f) => store.put_file(to, f).await.map(|_| ()),
        }
        .map_err(|e| unavailable("placing a shard in the store", &e))
    }
    for r in futures_util::future::join_all(placed.iter().map(|(s, to)| one(store, s, to))).await {
        r?;
    }
    Ok(())
}

/// After the commit: the uploads (handed to the deleter) and received files the shards were
/// placed from.
pub fn remove_sources(deleter: &mpsc::UnboundedSender<String>, placed: &[(Source, String)]) {
    for (source, _) in placed {
        match source {
            Source::Object(k) => {
                let _ = deleter.send(k.clone());
            }
            Source::File(f) => {
                let _ = std::fs::remove_file(f);
            }
        }
    }
}

/// Deletes placed uploads in batches: the keys that arrived while the last batch was deleted
/// go in one request. (A key lost to a crash before its delete is swept.)
pub async fn deleter(store: Store, mut keys: mpsc::UnboundedReceiver<String>) {
    while let Some(first) = keys.recv().await {
        let mut batch = vec![first];
        while batch.len() < 1000
            && let Ok(k) = keys.try_recv()
        {
            batch.push(k);
        }
        for e in store.delete_many(&batch).await {
            tracing::warn!("removing placed uploads: {e}");
        }
    }
}

/// Whether an entity tag is an MD5 (S3's tag of a single-part upload without KMS encryption).
fn md5_of_tag(tag: &str) -> Option<&str> {
    let t = tag.trim_matches('"');
    (t.len() == 32 && t.bytes().all(|b| b.is_ascii_hexdigit())).then_some(t)
}

impl Book {
    /// Intake of a shard its worker uploaded to the store, under the lease's upload key: it
    /// must be there with the announced size and tag (and, where the tag is the store's MD5,
    /// the worker's MD5), hold the unit's seeds with the campaign's spec, preset and planner.
    pub async fn complete_object(
        &self,
        lease_id: &str,
        sha256: &str,
        bytes: u64,
        e_tag: &str,
        md5: &str,
    ) -> Result<Completion> {
        let Some(store) = &self.shard_store else {
            return Err(BookError::Invalid(
                "this coordinator keeps shards on its own disk: stream the shard in the completion".into(),
            ));
        };
        let (cid, spec, unit) = self.lease_unit(lease_id).await?;
        let key = upload_key(lease_id);
        let url = store.url_of(&key);
        let (object, head) = match store.shard_head(&key).await {
            Ok(h) => h,
            Err(StoreError::NotFound { .. }) => {
                return Err(BookError::Invalid(format!(
                    "lease {lease_id}: no object at {url} (upload the shard before completing)"
                )));
            }
            Err(StoreError::Shard(e)) => return Err(BookError::Invalid(format!("lease {lease_id}: {e}"))),
            Err(e) => return Err(unavailable(&format!("reading {url}"), &e)),
        };
        let other = |what: String| {
            Err(BookError::Invalid(format!("{url}: {what}: not the bytes the worker announced")))
        };
        if object.bytes != bytes {
            return other(format!("{} bytes, the completion says {bytes}", object.bytes));
        }
        if !e_tag.is_empty() && object.e_tag != e_tag {
            return other(format!("tagged {}, the upload was answered {e_tag}", object.e_tag));
        }
        if let Some(theirs) = md5_of_tag(&object.e_tag)
            && !theirs.eq_ignore_ascii_case(md5)
        {
            return other(format!("the store's MD5 is {theirs}, the worker's {md5}"));
        }
        let meta = head.meta();
        check_seeds(head.episodes(), &meta, &spec, unit)?;
        let summaries = head.recorded_summaries().ok_or_else(|| {
            BookError::Invalid(format!(
                "{url}: no h2r.summaries record (a shard of an older h2r): stream it in the completion"
            ))
        })?;
        let rows = check_summaries(summaries, head.episodes(), &spec, unit)?;
        let checked = (rows, head.episodes().to_vec(), meta, bytes);
        self.submit((cid, &spec.name, unit), lease_id, sha256, Source::Object(key), checked).await
    }

    /// Deletes uploads in `incoming/` whose lease is not live (a worker killed after its
    /// upload, a completion refused); returns how many.
    pub async fn sweep_uploads(&self) -> Result<usize> {
        let Some(store) = &self.shard_store else { return Ok(0) };
        let listed = store.list(INCOMING).await.map_err(|e| unavailable("listing uploads", &e))?;
        let stale: Vec<String> = listed
            .into_iter()
            .map(|(key, _)| key)
            .filter(|key| {
                let lease = key.strip_prefix(&format!("{INCOMING}/")).and_then(|k| k.strip_suffix(".mcap"));
                !lease.is_some_and(|l| lock(&self.ledger).leases.contains_key(l))
            })
            .collect();
        let errors = store.delete_many(&stale).await;
        for e in &errors {
            tracing::warn!("removing stale uploads: {e}");
        }
        if !stale.is_empty() {
            tracing::info!(uploads = stale.len(), "removed uploads no lease will complete");
        }
        Ok(stale.len() - errors.len().min(stale.len()))
    }
}
