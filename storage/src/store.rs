//! Shards in an S3-compatible bucket (AWS S3, MinIO, Ceph RGW, GCS's S3 API), named by URL
//! `s3://bucket/prefix`, through the `object_store` crate. Credentials, region and endpoint come
//! from the usual `AWS_*` variables (`AWS_ENDPOINT`, `AWS_ALLOW_HTTP=true` for a test server on
//! plain HTTP). The local data directory stays the default store; it is not reached through here.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use futures_util::StreamExt;
use object_store::aws::{AmazonS3Builder, Checksum};
use object_store::path::Path as Key;
use object_store::{GetOptions, GetRange, ObjectStore, ObjectStoreExt, PutPayload};
use sha2::{Digest, Sha256};

use crate::shard::ShardHead;
use crate::shard::head::TAIL_BYTES;

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("store URL '{url}': {what}")]
    Url { url: String, what: String },
    #[error("{url}: {source}")]
    Object { url: String, source: object_store::Error },
    #[error("{url}: no such object")]
    NotFound { url: String },
    #[error(transparent)]
    Shard(#[from] crate::shard::ShardError),
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
}

pub type Result<T> = std::result::Result<T, StoreError>;

/// Whether an index's shard path (or a command's argument) names an object in a store rather
/// than a file.
pub fn is_url(s: &str) -> bool {
    s.starts_with("s3://")
}

/// An object's size and entity tag (for a single-part upload to S3, the MD5 of its bytes that
/// the store computed).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Object {
    pub bytes: u64,
    pub e_tag: String,
}

/// The process's client of `bucket`, made on first use: one HTTP client and connection pool
/// per bucket, however many stores, objects and URLs (`verify` of thousands of shards, the
/// cache, a worker's every upload) name it.
fn client(bucket: &str, url: &str) -> Result<Arc<dyn ObjectStore>> {
    static CLIENTS: std::sync::LazyLock<
        std::sync::Mutex<std::collections::HashMap<String, Arc<dyn ObjectStore>>>,
    > = std::sync::LazyLock::new(Default::default);
    let mut clients = CLIENTS.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(c) = clients.get(bucket) {
        return Ok(c.clone());
    }
    let c: Arc<dyn ObjectStore> = Arc::new(
        AmazonS3Builder::from_env()
            .with_bucket_name(bucket)
            .with_checksum_algorithm(Checksum::SHA256)
            .build()
            .map_err(|source| StoreError::Object { url: url.into(), source })?,
    );
    clients.insert(bucket.to_string(), c.clone());
    Ok(c)
}

/// A bucket and a key prefix in it.
#[derive(Clone, Debug)]
pub struct Store {
    /// `s3://bucket/prefix`, without a trailing slash.
    url: String,
    prefix: String,
    inner: Arc<dyn ObjectStore>,
}

impl Store {
    /// The store at `url` (`s3://bucket` or `s3://bucket/prefix`). Uploads carry their
    /// SHA-256 (`x-amz-checksum-sha256`): the store refuses bytes that do not hash to it.
    pub fn open(url: &str) -> Result<Store> {
        let bad = |what: &str| StoreError::Url { url: url.into(), what: what.into() };
        let rest =
            url.strip_prefix("s3://").ok_or_else(|| bad("only s3://BUCKET[/PREFIX] stores are supported"))?;
        let rest = rest.trim_end_matches('/');
        let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
        if bucket.is_empty() {
            return Err(bad("no bucket named"));
        }
        if prefix.split('/').any(|p| p.is_empty() || p == "." || p == "..") && !prefix.is_empty() {
            return Err(bad("the prefix has an empty, '.' or '..' part"));
        }
        Ok(Store { url: format!("s3://{rest}"), prefix: prefix.into(), inner: client(bucket, url)? })
    }

    /// The store and key of an object's URL, `s3://bucket/key`.
    pub fn open_object(url: &str) -> Result<(Store, String)> {
        let rest = url.strip_prefix("s3://").unwrap_or("");
        let Some((bucket, key)) = rest.split_once('/').filter(|(_, k)| !k.is_empty()) else {
            return Err(StoreError::Url { url: url.into(), what: "expected s3://BUCKET/KEY".into() });
        };
        Ok((Store::open(&format!("s3://{bucket}"))?, key.to_string()))
    }

    pub fn url(&self) -> &str {
        &self.url
    }

    /// The URL of `key` (relative to the prefix).
    pub fn url_of(&self, key: &str) -> String {
        format!("{}/{key}", self.url)
    }

    fn key(&self, key: &str) -> Key {
        if self.prefix.is_empty() { Key::from(key) } else { Key::from(format!("{}/{key}", self.prefix)) }
    }

    fn err(&self, key: &str) -> impl FnOnce(object_store::Error) -> StoreError + '_ {
        let url = self.url_of(key);
        move |source| match source {
            object_store::Error::NotFound { .. } => StoreError::NotFound { url },
            source => StoreError::Object { url, source },
        }
    }

    /// Uploads `bytes` as `key` in one PUT (the object appears whole or not at all).
    pub async fn put(&self, key: &str, bytes: impl Into<bytes::Bytes>) -> Result<Object> {
        let bytes: bytes::Bytes = bytes.into();
        let n = bytes.len() as u64;
        let r = self.inner.put(&self.key(key), PutPayload::from(bytes)).await.map_err(self.err(key))?;
        Ok(Object { bytes: n, e_tag: r.e_tag.unwrap_or_default() })
    }

    /// Uploads the file at `path` as `key`.
    pub async fn put_file(&self, key: &str, path: &Path) -> Result<Object> {
        let bytes =
            tokio::fs::read(path).await.map_err(|source| StoreError::Io { path: path.into(), source })?;
        self.put(key, bytes).await
    }

    /// The object's size and tag, and its last `n` bytes (all of it when smaller): one GET.
    pub async fn tail(&self, key: &str, n: u64) -> Result<(Object, Vec<u8>)> {
        let opts = GetOptions { range: Some(GetRange::Suffix(n)), ..Default::default() };
        let r = self.inner.get_opts(&self.key(key), opts).await.map_err(self.err(key))?;
        let object = Object { bytes: r.meta.size, e_tag: r.meta.e_tag.clone().unwrap_or_default() };
        let bytes = r.bytes().await.map_err(self.err(key))?;
        Ok((object, Vec::from(bytes)))
    }

    pub async fn range(&self, key: &str, r: Range<u64>) -> Result<Vec<u8>> {
        Ok(self.inner.get_range(&self.key(key), r).await.map_err(self.err(key))?.to_vec())
    }

    /// The shard's tables from its last bytes (a second ranged GET when they do not fit in
    /// [`TAIL_BYTES`]); its size and tag with them.
    pub async fn shard_head(&self, key: &str) -> Result<(Object, ShardHead)> {
        let (object, tail) = self.tail(key, TAIL_BYTES).await?;
        let (store, k, url) = (self.clone(), key.to_string(), self.url_of(key));
        let handle = tokio::runtime::Handle::current();
        let len = object.bytes;
        let head = tokio::task::spawn_blocking(move || {
            let mut fetch = |r: Range<u64>| {
                handle.block_on(store.range(&k, r)).map_err(|e| std::io::Error::other(e.to_string()))
            };
            ShardHead::read(Path::new(&url), len, tail, &mut fetch)
        })
        .await
        .map_err(|e| StoreError::Io { path: self.url_of(key).into(), source: std::io::Error::other(e) })??;
        Ok((object, head))
    }

    /// Server-side copy (the bytes never come here).
    pub async fn copy(&self, from: &str, to: &str) -> Result<()> {
        self.inner.copy(&self.key(from), &self.key(to)).await.map_err(self.err(from))
    }

    /// Deletes `key`; a missing object is no error.
    pub async fn delete(&self, key: &str) -> Result<()> {
        match self.inner.delete(&self.key(key)).await {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(self.err(key)(e)),
        }
    }

    /// Deletes `keys` in as few requests as the store allows (S3: 1,000 a request); returns the
    /// errors, each with its key.
    pub async fn delete_many(&self, keys: &[String]) -> Vec<StoreError> {
        let paths: Vec<object_store::Result<Key>> = keys.iter().map(|k| Ok(self.key(k))).collect();
        let mut done = self.inner.delete_stream(futures_util::stream::iter(paths).boxed());
        let mut errors = Vec::new();
        while let Some(r) = done.next().await {
            match r {
                Ok(_) | Err(object_store::Error::NotFound { .. }) => {}
                Err(source) => errors.push(StoreError::Object { url: self.url.clone(), source }),
            }
        }
        errors
    }

    /// The keys under `dir` (relative to the prefix), with their sizes.
    pub async fn list(&self, dir: &str) -> Result<Vec<(String, u64)>> {
        let base = self.key(dir);
        let strip = if self.prefix.is_empty() { String::new() } else { format!("{}/", self.prefix) };
        let mut out = Vec::new();
        let mut s = self.inner.list(Some(&base));
        while let Some(m) = s.next().await {
            let m = m.map_err(self.err(dir))?;
            let k = m.location.to_string();
            out.push((k.strip_prefix(&strip).unwrap_or(&k).to_string(), m.size));
        }
        out.sort();
        Ok(out)
    }

    /// The object's size and hex SHA-256, hashed as it streams in (nothing written to disk).
    pub async fn sha256(&self, key: &str) -> Result<(u64, String)> {
        let r = self.inner.get(&self.key(key)).await.map_err(self.err(key))?;
        let mut s = r.into_stream();
        let (mut h, mut n) = (Sha256::new(), 0u64);
        while let Some(b) = s.next().await {
            let b = b.map_err(self.err(key))?;
            n += b.len() as u64;
            h.update(&b);
        }
        Ok((n, hex::encode(h.finalize())))
    }

    /// Downloads `key` to `to`: written beside it under a hidden name, then renamed.
    pub async fn download(&self, key: &str, to: &Path) -> Result<u64> {
        use tokio::io::AsyncWriteExt;
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| StoreError::Io { path, source }
        };
        let tmp = crate::shard::writer::temporary_path(to);
        if let Some(dir) = to.parent() {
            tokio::fs::create_dir_all(dir).await.map_err(io(dir))?;
        }
        let r = self.inner.get(&self.key(key)).await.map_err(self.err(key))?;
        let mut f = tokio::fs::File::create(&tmp).await.map_err(io(&tmp))?;
        let mut s = r.into_stream();
        let mut n = 0u64;
        while let Some(b) = s.next().await {
            let b = match b {
                Ok(b) => b,
                Err(e) => {
                    let _ = tokio::fs::remove_file(&tmp).await;
                    return Err(self.err(key)(e));
                }
            };
            n += b.len() as u64;
            f.write_all(&b).await.map_err(io(&tmp))?;
        }
        f.flush().await.map_err(io(&tmp))?;
        drop(f);
        tokio::fs::rename(&tmp, to).await.map_err(io(to))?;
        Ok(n)
    }
}

/// Shards of a store kept on local disk for readers (`train`, `export`, `shard inspect`): at
/// most `limit` bytes; the least recently used go first.
#[derive(Clone, Debug)]
pub struct ShardCache {
    pub dir: PathBuf,
    pub limit: u64,
}

impl ShardCache {
    /// The local copy of the shard at `url`, downloaded unless the cache holds it with the
    /// object's size.
    pub async fn local(&self, url: &str) -> Result<PathBuf> {
        let (store, key) = Store::open_object(url)?;
        let bytes = store.inner.head(&store.key(&key)).await.map_err(store.err(&key))?.size;
        if bytes > self.limit {
            return Err(StoreError::Url {
                url: url.into(),
                what: format!("{bytes} bytes, more than the shard cache's limit of {}", self.limit),
            });
        }
        let bucket = url.trim_start_matches("s3://").split('/').next().unwrap_or("");
        let path = self.dir.join(bucket).join(&key);
        match tokio::fs::metadata(&path).await {
            Ok(m) if m.len() == bytes => {
                // Used now: the eviction's order is by modification time.
                let _ = std::fs::File::options()
                    .append(true)
                    .open(&path)
                    .and_then(|f| f.set_modified(std::time::SystemTime::now()));
                return Ok(path);
            }
            _ => {}
        }
        self.make_room(bytes)?;
        store.download(&key, &path).await?;
        Ok(path)
    }

    /// Removes the least recently used files until `incoming` more bytes fit.
    fn make_room(&self, incoming: u64) -> Result<()> {
        let mut files: Vec<(std::time::SystemTime, u64, PathBuf)> = walkdir::WalkDir::new(&self.dir)
            .into_iter()
            .flatten()
            .filter(|e| e.file_type().is_file())
            .filter_map(|e| {
                let m = e.metadata().ok()?;
                Some((m.modified().ok()?, m.len(), e.into_path()))
            })
            .collect();
        files.sort();
        let mut used: u64 = files.iter().map(|f| f.1).sum();
        for (_, n, p) in files {
            if used + incoming <= self.limit {
                break;
            }
            std::fs::remove_file(&p).map_err(|source| StoreError::Io { path: p.clone(), source })?;
            used -= n;
        }
        Ok(())
    }
}

/// The local file of an indexed shard: `DIR/PATH`, or the cached copy of an object.
pub async fn local_shard(data: &Path, shard: &str, cache: &ShardCache) -> Result<PathBuf> {
    if is_url(shard) { cache.local(shard).await } else { Ok(data.join(shard)) }
}
