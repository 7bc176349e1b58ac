//! The recording's file, written with `O_DIRECT`: whole aligned blocks from the recorder's own
//! buffer straight to the device, bypassing the page cache.
//!
//! Why: at 50 Hz the frames are about 15 MB/s. Through the page cache the kernel copies every
//! byte and does the filesystem's delayed-allocation bookkeeping per page; on the 2-core test
//! machine that alone cost about 1.2 ns a byte (`dd bs=1M`: 1.8 % of a core at 15 MB/s), more
//! than the recorder's whole budget. With `O_DIRECT` the same writes cost about 0.2 ns a byte,
//! the dirty pages of a long flight never crowd the hot processes' memory, and writeback never
//! stalls them. The price is alignment: the device takes whole blocks from an aligned buffer
//! at an aligned offset, so this writer keeps the file's last, partial block in memory and
//! rewrites it as it fills.
//!
//! **Nothing reaches the file but at a flush.** The buffer grows to hold what was written since
//! the last [`DirectFile::flush`], and it seeks within that (the MCAP writer writes each chunk
//! straight into it and goes back to fill in the chunk's header and length), so the chunks
//! are built in place, with no copy of their own, and the file only ever receives whole
//! chunks. The recording flushes after each couple of MiB and at least every `flush_ms`.
//!
//! **What a flush leaves in the file.** [`DirectFile::flush`] writes everything so far, the
//! partial last block padded up to the block boundary with an MCAP private record
//! ([`PAD_OPCODE`], which MCAP readers skip): a recorder killed after a flush leaves a file
//! whose bytes are exactly what it wrote, then one record readers ignore. The next write
//! rewrites that block from the same offset; bytes before the logical end never change, so
//! the file is consistent at every instant. [`DirectFile::finish`] cuts the padding off.
//!
//! A filesystem without `O_DIRECT` (some network and FUSE filesystems, older kernels' tmpfs)
//! refuses the flag when it is set on the open file, or fails the first write with `EINVAL`:
//! the file is then written through the page cache, by the same code, and
//! [`DirectFile::direct`] says so.

use std::fs::File;
use std::io::{self, Seek, SeekFrom, Write};
use std::os::unix::fs::FileExt;
use std::path::Path;

/// The device block every write is aligned to (offset, length and buffer address): 4 KiB, the
/// logical block of current SSDs and SD cards and a multiple of the older 512 B.
pub const BLOCK: usize = 4096;

/// The private MCAP opcode of the padding record (MCAP reserves 0x80–0xFF for applications;
/// readers skip records they do not know).
pub const PAD_OPCODE: u8 = 0xE5;

/// An MCAP record's opcode and length prefix: the smallest padding record.
const RECORD_PREFIX: usize = 1 + 8;

/// A byte buffer whose usable part starts at a [`BLOCK`]-aligned address: a `Vec` one block
/// longer than asked, used from its first aligned byte (no `unsafe`, no custom allocator).
struct AlignedBuffer {
    storage: Vec<u8>,
    start: usize,
    capacity: usize,
}

impl AlignedBuffer {
    fn new(capacity: usize) -> Self {
        let storage = vec![0u8; capacity + BLOCK];
        let start = (BLOCK - storage.as_ptr() as usize % BLOCK) % BLOCK;
        Self {
            storage,
            start,
            capacity,
        }
    }

    fn bytes(&self) -> &[u8] {
        &self.storage[self.start..self.start + self.capacity]
    }

    fn bytes_mut(&mut self) -> &mut [u8] {
        &mut self.storage[self.start..self.start + self.capacity]
    }
}

/// A file written in aligned blocks with `O_DIRECT` (or, where the filesystem refuses it,
/// through the page cache in the same blocks).
pub struct DirectFile {
    file: File,
    buffer: AlignedBuffer,
    /// Bytes in the buffer; `buffer[..len]` is the file from `base` on.
    len: usize,
    /// Where the next write goes, in the buffer (`..=len`).
    cursor: usize,
    /// File offset of the buffer's first byte (a multiple of [`BLOCK`]).
    base: u64,
    direct: bool,
    /// `write` calls to the kernel.
    writes: u64,
}

impl std::fmt::Debug for DirectFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DirectFile")
            .field("len", &self.len)
            .field("base", &self.base)
            .field("direct", &self.direct)
            .field("writes", &self.writes)
            .finish_non_exhaustive()
    }
}

fn is_einval(e: &io::Error) -> bool {
    e.raw_os_error() == Some(nix::libc::EINVAL)
}

impl DirectFile {
    /// Opens `path` with `options` (its `write`/`create` flags), then sets `O_DIRECT` unless
    /// `direct` is false or the filesystem refuses it. `buffer`: the bytes the buffer holds
    /// before it grows (rounded up to whole blocks, at least two).
    pub fn open(
        path: &Path,
        options: &std::fs::OpenOptions,
        buffer: usize,
        direct: bool,
    ) -> io::Result<Self> {
        // Opened without the flag, then the flag set: a filesystem that refuses it fails the
        // `fcntl` with the file open as asked, where an `open` with the flag could fail after
        // creating the file (and a retry with `create_new` would then find it there).
        let file = options.open(path)?;
        let mut this = Self {
            file,
            buffer: AlignedBuffer::new(buffer.div_ceil(BLOCK).max(2) * BLOCK),
            len: 0,
            cursor: 0,
            base: 0,
            direct: false,
            writes: 0,
        };
        if direct && let Err(e) = this.set_direct(true) {
            tracing::info!(
                path = %path.display(),
                "the filesystem does not take O_DIRECT ({e}): the recording goes through the page \
                 cache"
            );
        }
        Ok(this)
    }

    /// Whether the writes bypass the page cache.
    pub fn direct(&self) -> bool {
        self.direct
    }

    /// How many `write` calls the file has had (one per flush that had data).
    pub fn writes(&self) -> u64 {
        self.writes
    }

    /// The file's length so far (what was written to this writer).
    pub fn position(&self) -> u64 {
        self.base + self.len as u64
    }

    /// Makes room for `needed` bytes in the buffer (a larger aligned buffer, the bytes so far
    /// copied over: only when more arrives between two flushes than it ever held).
    fn reserve(&mut self, needed: usize) {
        if needed <= self.buffer.capacity {
            return;
        }
        let capacity = needed.max(2 * self.buffer.capacity).div_ceil(BLOCK) * BLOCK;
        let mut bigger = AlignedBuffer::new(capacity);
        bigger.bytes_mut()[..self.len].copy_from_slice(&self.buffer.bytes()[..self.len]);
        self.buffer = bigger;
    }

    /// Writes `buffer[..end]` (whole blocks) at `base`. An `EINVAL` with `O_DIRECT` (a
    /// filesystem that took the flag at open but not the write) turns the flag off and retries.
    fn write_blocks(&mut self, end: usize) -> io::Result<()> {
        debug_assert!(end.is_multiple_of(BLOCK));
        let result = self
            .file
            .write_all_at(&self.buffer.bytes()[..end], self.base);
        let result = match result {
            Err(e) if self.direct && is_einval(&e) => {
                self.set_direct(false)?;
                self.file
                    .write_all_at(&self.buffer.bytes()[..end], self.base)
            }
            r => r,
        };
        result?;
        self.writes += 1;
        Ok(())
    }

    fn set_direct(&mut self, on: bool) -> io::Result<()> {
        use nix::fcntl::{FcntlArg, OFlag, fcntl};
        let flags = fcntl(&self.file, FcntlArg::F_GETFL).map_err(io::Error::from)?;
        let mut flags = OFlag::from_bits_truncate(flags);
        flags.set(OFlag::O_DIRECT, on);
        fcntl(&self.file, FcntlArg::F_SETFL(flags)).map_err(io::Error::from)?;
        self.direct = on;
        Ok(())
    }

    /// Moves the buffer on past its whole blocks (already in the file): the partial last
    /// block goes to the front.
    fn advance(&mut self) {
        let whole = self.len / BLOCK * BLOCK;
        self.buffer.bytes_mut().copy_within(whole..self.len, 0);
        self.len -= whole;
        self.cursor = self.len;
        self.base += whole as u64;
    }

    /// Fills the rest of the partial last block with a padding record (into the next block
    /// when fewer than its 9 prefix bytes are left); returns where the padded data ends.
    fn pad(&mut self) -> usize {
        if self.len.is_multiple_of(BLOCK) {
            return self.len;
        }
        let mut end = self.len.div_ceil(BLOCK) * BLOCK;
        if end - self.len < RECORD_PREFIX {
            end += BLOCK;
        }
        self.reserve(end);
        let body = (end - self.len - RECORD_PREFIX) as u64;
        let bytes = self.buffer.bytes_mut();
        bytes[self.len] = PAD_OPCODE;
        bytes[self.len + 1..self.len + RECORD_PREFIX].copy_from_slice(&body.to_le_bytes());
        bytes[self.len + RECORD_PREFIX..end].fill(0);
        end
    }

    /// Writes everything, cuts the padding off, and makes the file's data and length durable
    /// (`fsync`). The writer is not used after.
    pub fn finish(&mut self) -> io::Result<()> {
        self.flush()?;
        self.file.set_len(self.position())?;
        self.file.sync_all()
    }
}

impl Write for DirectFile {
    /// Into the buffer at the cursor (growing it if need be); the file gets it at a flush.
    fn write(&mut self, data: &[u8]) -> io::Result<usize> {
        let end = self.cursor + data.len();
        self.reserve(end);
        self.buffer.bytes_mut()[self.cursor..end].copy_from_slice(data);
        self.cursor = end;
        self.len = self.len.max(end);
        Ok(data.len())
    }

    /// Everything written so far reaches the file (the kernel, and with `O_DIRECT` the device),
    /// the partial last block padded (module docs).
    fn flush(&mut self) -> io::Result<()> {
        let end = self.pad();
        if end > 0 {
            self.write_blocks(end)?;
        }
        self.advance();
        Ok(())
    }
}

impl Seek for DirectFile {
    /// Within what was written since the last flush (which is all the MCAP writer seeks in:
    /// back to the header of the chunk it is finishing, and to the end again).
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        let (from, by) = match to {
            SeekFrom::Start(p) => (0, i128::from(p)),
            SeekFrom::End(d) => (self.position(), i128::from(d)),
            SeekFrom::Current(d) => (self.base + self.cursor as u64, i128::from(d)),
        };
        let target = i128::from(from) + by;
        let base = i128::from(self.base);
        if target < base || target > i128::from(self.position()) {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "seek to {target}: only the unflushed bytes {}..{} can be rewritten",
                    self.base,
                    self.position()
                ),
            ));
        }
        self.cursor = (target - base) as usize;
        Ok(target as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn open(path: &Path, buffer: usize) -> DirectFile {
        let mut o = std::fs::OpenOptions::new();
        o.write(true).create_new(true);
        DirectFile::open(path, &o, buffer, true).expect("open")
    }

    /// The records of a padded file: `(opcode, body length)`, from `from` to the end.
    fn records(bytes: &[u8], from: usize) -> Vec<(u8, u64)> {
        let mut at = from;
        let mut out = Vec::new();
        while at + RECORD_PREFIX <= bytes.len() {
            let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().expect("8"));
            out.push((bytes[at], len));
            at += RECORD_PREFIX + len as usize;
        }
        assert_eq!(at, bytes.len(), "records end at the file's end");
        out
    }

    /// A record of `len` body bytes, each `fill`.
    fn record(opcode: u8, len: usize, fill: u8) -> Vec<u8> {
        let mut r = vec![opcode];
        r.extend_from_slice(&(len as u64).to_le_bytes());
        r.extend(std::iter::repeat_n(fill, len));
        r
    }

    #[test]
    fn a_flushed_file_is_what_was_written_then_one_padding_record() {
        let dir = emtrack_tests::TempDir::new("direct");
        for direct in [true, false] {
            flushed_files_are_what_was_written(&dir.path().join(format!("f{direct}")), direct);
        }
    }

    fn flushed_files_are_what_was_written(path: &Path, direct: bool) {
        let path = path.to_owned();
        let mut o = std::fs::OpenOptions::new();
        o.write(true).create_new(true);
        let mut f = DirectFile::open(&path, &o, 3 * BLOCK, direct).expect("open");
        if !direct {
            assert!(!f.direct());
        }
        let mut written = Vec::new();
        // Record sizes that cross blocks and the buffer's end, and leave every kind of gap
        // before a block boundary (including fewer than the 9 bytes of a padding record).
        for (k, len) in [100, 5000, 3980, 1, 12_000, 4086, 20_000]
            .into_iter()
            .enumerate()
        {
            let r = record(k as u8 + 1, len, k as u8 + 1);
            f.write_all(&r).expect("write");
            written.extend_from_slice(&r);
            f.flush().expect("flush");
            let file = std::fs::read(&path).expect("read");
            assert_eq!(file.len() % BLOCK, 0, "whole blocks");
            assert_eq!(&file[..written.len()], &written[..], "after record {k}");
            let tail = records(&file, written.len());
            assert!(
                tail.is_empty() || (tail.len() == 1 && tail[0].0 == PAD_OPCODE),
                "after record {k}: {tail:?}"
            );
            assert_eq!(f.position(), written.len() as u64);
        }
        f.finish().expect("finish");
        assert_eq!(std::fs::read(&path).expect("read"), written, "padding cut");
    }

    #[test]
    fn nothing_reaches_the_file_before_a_flush_and_seeks_rewrite_the_unflushed_bytes() {
        let dir = emtrack_tests::TempDir::new("direct");
        let path = dir.path().join("f");
        let mut f = open(&path, 2 * BLOCK);
        let data: Vec<u8> = (0..3 * BLOCK + 10).map(|i| (i % 251) as u8).collect();
        f.write_all(&data).expect("write");
        assert!(
            std::fs::read(&path).expect("read").is_empty(),
            "not before a flush"
        );
        assert_eq!(f.writes(), 0);
        // Back to rewrite 4 bytes (a chunk's header), then on at the end.
        assert_eq!(f.seek(SeekFrom::Start(100)).expect("seek"), 100);
        f.write_all(&[9, 9, 9, 9]).expect("rewrite");
        assert_eq!(f.seek(SeekFrom::End(0)).expect("end"), data.len() as u64);
        f.write_all(&[7]).expect("append");
        f.flush().expect("flush");
        assert_eq!(f.writes(), 1);
        let mut want = data.clone();
        want[100..104].copy_from_slice(&[9, 9, 9, 9]);
        want.push(7);
        // What was flushed is in the file for good: no seeking back into it.
        let e = f.seek(SeekFrom::Start(100)).expect_err("flushed");
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
        assert!(f.seek(SeekFrom::End(1)).is_err(), "past the end");
        f.finish().expect("finish");
        assert_eq!(std::fs::read(&path).expect("read"), want);
    }

    #[test]
    fn the_buffer_is_aligned() {
        for _ in 0..8 {
            let b = AlignedBuffer::new(2 * BLOCK);
            assert_eq!(b.bytes().as_ptr() as usize % BLOCK, 0);
            assert_eq!(b.bytes().len(), 2 * BLOCK);
        }
    }
}
