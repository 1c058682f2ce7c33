//! A shard's tables read through ranged reads, for an object in a store: the summary section
//! and the metadata records at the end of the file, never the chunks before them.

use std::collections::BTreeMap;
use std::io::{Read, Seek, SeekFrom};
use std::ops::Range;
use std::path::{Path, PathBuf};

use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};

use super::reader::{MAX_RECORD_BYTES, Tables};
use super::{EpisodeEntry, Result, ShardError, ShardMeta};
use crate::record::{EpisodeInfo, EpisodeOutcome};

/// Bytes read from the end of a shard first: its metadata records and summary section (some
/// 3 KB per episode and 30 KB) fit in it for units of up to 32 episodes, so one read usually
/// does. Under glibc's 128 KiB threshold for mapping an allocation: a buffer this size is
/// reused rather than mapped, faulted in and unmapped at every read.
pub const TAIL_BYTES: u64 = 120 << 10;

/// The longest gap before a held range that a miss fetches whole.
const GAP_BYTES: u64 = 64 << 10;

/// The tables of a shard known only by ranges of its bytes.
pub struct ShardHead {
    path: PathBuf,
    bytes: u64,
    meta: BTreeMap<String, String>,
    episodes: Vec<EpisodeEntry>,
    recorded: Option<Vec<(EpisodeInfo, EpisodeOutcome)>>,
}

/// The bytes of a `len`-byte object, fetched by range as the reader asks: the tail it starts
/// with, and each other range asked for fetched alone (the `h2r.shard` record sits at the
/// file's start, far from the tail).
struct Ranged<'f> {
    len: u64,
    pieces: Vec<(u64, Vec<u8>)>,
    pos: u64,
    fetch: &'f mut dyn FnMut(Range<u64>) -> std::io::Result<Vec<u8>>,
}

impl Ranged<'_> {
    fn range(&mut self, r: Range<u64>) -> std::io::Result<&[u8]> {
        if r.end > self.len || r.start > r.end {
            return Err(std::io::Error::new(
                std::io::ErrorKind::UnexpectedEof,
                "a range past the object's end",
            ));
        }
        let held = |(s, b): &(u64, Vec<u8>)| *s <= r.start && r.end <= s + b.len() as u64;
        let i = match self.pieces.iter().position(held) {
            Some(i) => i,
            None => {
                // Up to the next piece when it is near (the summary section before the tail,
                // read a record at a time), so that one request gives the rest of the way.
                let next = self.pieces.iter().map(|p| p.0).filter(|&s| s >= r.end).min();
                let r = match next {
                    Some(n) if n - r.start <= GAP_BYTES => r.start..n,
                    _ => r.clone(),
                };
                let got = (self.fetch)(r.clone())?;
                if got.len() as u64 != r.end - r.start {
                    return Err(std::io::Error::new(
                        std::io::ErrorKind::UnexpectedEof,
                        "a short ranged read",
                    ));
                }
                self.pieces.push((r.start, got));
                self.pieces.len() - 1
            }
        };
        let (s, b) = &self.pieces[i];
        Ok(&b[(r.start - s) as usize..(r.end - s) as usize])
    }
}

impl Read for Ranged<'_> {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        let n = (out.len() as u64).min(self.len.saturating_sub(self.pos));
        let pos = self.pos;
        out[..n as usize].copy_from_slice(self.range(pos..pos + n)?);
        self.pos += n;
        Ok(n as usize)
    }
}

impl Seek for Ranged<'_> {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        let p = match to {
            SeekFrom::Start(p) => Some(p),
            SeekFrom::End(d) => self.len.checked_add_signed(d),
            SeekFrom::Current(d) => self.pos.checked_add_signed(d),
        };
        self.pos = p.ok_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidInput, "seek before 0"))?;
        Ok(self.pos)
    }
}

impl ShardHead {
    /// Reads the tables of the `len`-byte shard named `path`, whose last bytes are `tail`
    /// (at most `len`), asking `fetch` for any range before them that it needs.
    pub fn read(
        path: &Path,
        len: u64,
        tail: Vec<u8>,
        fetch: &mut dyn FnMut(Range<u64>) -> std::io::Result<Vec<u8>>,
    ) -> Result<ShardHead> {
        if (tail.len() as u64) > len {
            return Err(ShardError::invalid(path, "more tail bytes than the object holds"));
        }
        if len < 8 || !tail.ends_with(mcap::MAGIC) {
            return Err(ShardError::invalid(
                path,
                "truncated: no MCAP footer at the end (an interrupted upload?)",
            ));
        }
        let mut r = Ranged { len, pieces: vec![(len - tail.len() as u64, tail)], pos: 0, fetch };
        let mut reader = SummaryReader::new_with_options(
            SummaryReaderOptions::default().with_file_size(len).with_record_length_limit(MAX_RECORD_BYTES),
        );
        while let Some(event) = reader.next_event() {
            match event.map_err(ShardError::mcap(path))? {
                SummaryReadEvent::ReadRequest(n) => {
                    let got = r.read(reader.insert(n)).map_err(ShardError::io(path))?;
                    reader.notify_read(got);
                }
                SummaryReadEvent::SeekRequest(to) => {
                    let pos = r.seek(to).map_err(ShardError::io(path))?;
                    reader.notify_seeked(pos);
                }
            }
        }
        let summary = reader
            .finish()
            .ok_or_else(|| ShardError::invalid(path, "no summary section; shards always have one"))?;
        let mut records = Vec::with_capacity(summary.metadata_indexes.len());
        for idx in &summary.metadata_indexes {
            if idx.length as usize > MAX_RECORD_BYTES {
                return Err(ShardError::invalid(path, format!("metadata record of {} bytes", idx.length)));
            }
            let end = idx.offset.saturating_add(idx.length);
            let bytes = r.range(idx.offset..end).map_err(ShardError::io(path))?;
            let at_start = mcap::records::MetadataIndex { offset: 0, ..idx.clone() };
            records.push(mcap::read::metadata(bytes, &at_start).map_err(ShardError::mcap(path)));
        }
        let Tables { meta, episodes, recorded } = Tables::read(path, records.into_iter())?;
        Ok(ShardHead { path: path.to_path_buf(), bytes: len, meta, episodes, recorded })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    pub fn episodes(&self) -> &[EpisodeEntry] {
        &self.episodes
    }

    pub fn meta(&self) -> ShardMeta {
        Tables::shard_meta(&self.meta)
    }

    /// Every episode's info and outcome, from the `h2r.summaries` record; `None` for shards of
    /// versions that did not write it (their chunks must be read instead).
    pub fn recorded_summaries(&self) -> Option<&[(EpisodeInfo, EpisodeOutcome)]> {
        self.recorded.as_deref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shard::{ShardOptions, ShardReader, ShardWriter};

    fn shard(dir: &Path, seeds: std::ops::Range<u64>) -> PathBuf {
        let path = dir.join("s.mcap");
        let meta = ShardMeta { campaign: "c".into(), ..Default::default() };
        let mut w = ShardWriter::create(&path, meta, &ShardOptions::default()).unwrap();
        for seed in seeds {
            w.append(&crate::record::Episode::stepless(seed, "c", "scripted")).unwrap();
        }
        w.finish().unwrap();
        path
    }

    #[test]
    fn the_tables_from_the_tail_equal_the_whole_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = shard(dir.path(), 3..9);
        let all = std::fs::read(&path).unwrap();
        let whole = ShardReader::open(&path).unwrap();
        let chunks = whole.summaries().unwrap();
        assert_eq!(
            whole.recorded_summaries().unwrap(),
            chunks.as_slice(),
            "the record is what the chunks hold"
        );
        // A tail too short for the summary: the reader asks for what it lacks, once.
        for tail in [64usize, 4096, all.len()] {
            let mut asked = Vec::new();
            let mut fetch = |r: Range<u64>| {
                asked.push(r.clone());
                Ok(all[r.start as usize..r.end as usize].to_vec())
            };
            let t = all[all.len() - tail..].to_vec();
            let head = ShardHead::read(&path, all.len() as u64, t, &mut fetch).unwrap();
            assert_eq!(head.episodes(), whole.episodes());
            assert_eq!(head.meta(), whole.meta());
            assert_eq!(head.recorded_summaries().unwrap(), chunks.as_slice());
            assert_eq!(asked.is_empty(), tail == all.len(), "{asked:?}");
            // A few requests: the rest of the summary, the `h2r.shard` record at the start.
            assert!(asked.len() <= 3, "{asked:?}");
        }
        // A truncated object is named as such.
        let cut = all[..all.len() - 100].to_vec();
        let mut none = |_: Range<u64>| -> std::io::Result<Vec<u8>> { unreachable!() };
        let e = ShardHead::read(&path, cut.len() as u64, cut, &mut none).err().unwrap().to_string();
        assert!(e.contains("truncated"), "{e}");
    }
}
