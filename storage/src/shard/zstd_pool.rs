//! The zstd decoder the shard reader gives its MCAP readers: one decoding context per thread,
//! reused. mcap's built-in decoder makes a context per reader, and a reader is made for every
//! read (the coordinator's check of each upload, each episode a loader reads); making a context
//! costs more than decoding a small chunk (it allocates about 100 KB and asks the CPU for its
//! features, an instruction that traps to the hypervisor on a virtual machine).
//!
//! Sharing one context among the readers of a thread is safe because mcap's indexed reader
//! decodes each chunk whole inside one call and resets the decoder after it: between calls the
//! context holds nothing of any chunk.

use std::cell::RefCell;

use mcap::sans_io::decompressor::{DecompressResult, Decompressor};
use mcap::{McapError, McapResult};
use zstd::zstd_safe::{DStream, InBuffer, OutBuffer, ResetDirective, SafeResult, get_error_name};

thread_local! {
    static STREAM: RefCell<Option<DStream<'static>>> = const { RefCell::new(None) };
}

fn check(r: SafeResult) -> McapResult<usize> {
    r.map_err(|code| McapError::DecompressionError(get_error_name(code).into()))
}

/// Runs `f` on this thread's context, made on first use.
fn with_stream<T>(f: impl FnOnce(&mut DStream<'static>) -> McapResult<T>) -> McapResult<T> {
    STREAM.with(|cell| {
        let mut slot = cell.borrow_mut();
        let stream = match slot.as_mut() {
            Some(s) => s,
            None => {
                let mut s = DStream::create();
                check(s.init())?;
                slot.insert(s)
            }
        };
        f(stream)
    })
}

/// A `"zstd"` chunk decoder over this thread's context.
pub struct PooledZstd {
    need: usize,
}

impl PooledZstd {
    /// Ready to decode: whatever the thread's context was left doing (a reader dropped after a
    /// failed chunk) is reset first.
    pub fn new() -> McapResult<PooledZstd> {
        with_stream(|s| check(s.reset(ResetDirective::SessionOnly)))?;
        Ok(PooledZstd { need: 0 })
    }
}

impl Decompressor for PooledZstd {
    fn next_read_size(&self) -> usize {
        self.need
    }

    fn decompress(&mut self, src: &[u8], dst: &mut [u8]) -> McapResult<DecompressResult> {
        with_stream(|s| {
            let mut input = InBuffer::around(src);
            let mut output = OutBuffer::around(dst);
            self.need = check(s.decompress_stream(&mut output, &mut input))?;
            Ok(DecompressResult { consumed: input.pos, wrote: output.pos() })
        })
    }

    fn reset(&mut self) -> McapResult<()> {
        self.need = 0;
        with_stream(|s| check(s.reset(ResetDirective::SessionOnly))).map(|_| ())
    }

    fn name(&self) -> &'static str {
        "zstd"
    }
}

/// Decodes one whole zstd frame of exactly `dst.len()` bytes on this thread's context.
pub fn decode_frame(src: &[u8], dst: &mut [u8]) -> McapResult<()> {
    let mut d = PooledZstd::new()?;
    let (mut read, mut wrote) = (0, 0);
    let r = loop {
        if wrote == dst.len() {
            break Ok(());
        }
        let step = d.decompress(&src[read..], &mut dst[wrote..]);
        match step {
            Ok(s) if s.consumed == 0 && s.wrote == 0 => {
                break Err(McapError::DecompressionError("the frame ends early".into()));
            }
            Ok(s) => {
                read += s.consumed;
                wrote += s.wrote;
            }
            Err(e) => break Err(e),
        }
    };
    d.reset()?;
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode(d: &mut PooledZstd, frame: &[u8], len: usize) -> McapResult<Vec<u8>> {
        let mut out = vec![0u8; len];
        let (mut read, mut wrote) = (0, 0);
        while wrote < len {
            let r = d.decompress(&frame[read..], &mut out[wrote..])?;
            if r.consumed == 0 && r.wrote == 0 {
                return Err(McapError::DecompressionError("no progress".into()));
            }
            read += r.consumed;
            wrote += r.wrote;
        }
        d.reset()?;
        Ok(out)
    }

    #[test]
    fn one_context_decodes_many_chunks_and_recovers_from_a_damaged_one() {
        let a: Vec<u8> = (0..50_000u32).flat_map(|i| (i % 251).to_le_bytes()).collect();
        let b: Vec<u8> = b"another chunk, shorter".repeat(100);
        let (za, zb) = (zstd::bulk::compress(&a, 1).unwrap(), zstd::bulk::compress(&b, 1).unwrap());
        let mut d = PooledZstd::new().unwrap();
        assert_eq!(decode(&mut d, &za, a.len()).unwrap(), a);
        assert_eq!(decode(&mut d, &zb, b.len()).unwrap(), b);
        // A damaged frame fails mid-way and leaves the context dirty; the next decoder made on
        // this thread starts clean, as does the same one after its reset.
        let mut bad = za.clone();
        let mid = bad.len() / 2;
        bad.truncate(mid);
        bad.extend_from_slice(&[0xff; 64]);
        assert!(decode(&mut d, &bad, a.len()).is_err());
        let mut fresh = PooledZstd::new().unwrap();
        assert_eq!(decode(&mut fresh, &zb, b.len()).unwrap(), b);
        d.reset().unwrap();
        assert_eq!(decode(&mut d, &za, a.len()).unwrap(), a);
    }
}
