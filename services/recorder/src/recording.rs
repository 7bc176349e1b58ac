//! The MCAP file of a recording: its channels, its messages in chunks (zstd or plain), a
//! durable point at least every `flush_ms`, and a write failure that ends the recording but not
//! the process.
//!
//! Nothing reaches the file but at a flush (after every [`FLUSH_BYTES`] of messages, or a
//! chunk's worth if that is more, and at least every `flush_ms`), which completes the open
//! chunk first ([`crate::direct`]); what a SIGKILL loses is what came since (at most
//! `flush_ms` of data), and the file up to its last complete chunk opens in any MCAP reader
//! (without the summary and footer a clean stop adds, readers stream it).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use bytemuck::Pod;
use foxglove::Encode;

use crate::direct::DirectFile;

/// The recording is flushed when this much (or a chunk's worth, if `chunk_bytes` is more) has
/// been written since the last flush, and at least every `flush_ms`: the file's buffer holds
/// that and the chunk being finished, and the kernel gets one write of a few MiB at a time.
const FLUSH_BYTES: u64 = 2 << 20;

/// The file buffer's initial size: [`FLUSH_BYTES`] and a chunk (it grows for larger).
const WRITE_BUFFER: usize = 4 << 20;

/// Schema and message encoding of emtrack's own messages: the `#[repr(C)]` bytes of
/// `docs/messages.md`, little-endian, exactly as they were in shared memory.
pub const NATIVE_ENCODING: &str = "emtrack.repr_c";

/// An MCAP error with its cause (the I/O error under it: "No space left on device").
fn chain(e: mcap::McapError) -> String {
    format!("{:#}", anyhow::Error::from(e))
}

/// How a recording's chunks are compressed. (MCAP's third, LZ4, is not offered: on the demo's
/// noise-dominated frames it took as much CPU as zstd for twice the file: docs/recording.md.)
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    /// zstd at `zstd_level`.
    Zstd,
    /// None: the least CPU, a file the size of the data.
    None,
}

impl Compression {
    /// Its name in a config (`compression = "lz4"`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Zstd => "zstd",
            Self::None => "none",
        }
    }
}

/// How the file is written.
#[derive(Debug, Clone)]
pub struct FileOptions {
    /// Target uncompressed chunk size, bytes.
    pub chunk_bytes: u64,
    /// How the chunks are compressed.
    pub compression: Compression,
    /// zstd level (0: the library's default, 3).
    pub zstd_level: u32,
    /// Replace an existing file instead of refusing to.
    pub overwrite: bool,
    /// Write with `O_DIRECT` where the filesystem takes it ([`crate::direct`]).
    pub direct_io: bool,
}

/// What the file has taken: counted by the recorder as it writes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FileCounts {
    /// Messages the MCAP writer took (into its open chunk).
    pub messages: u64,
    /// Of which in the file as of the last successful flush (they survive a SIGKILL).
    pub messages_durable: u64,
    /// Write errors (the first one ends the recording).
    pub write_failures: u64,
    /// Messages not taken: the write failed, or the recording had ended on an error before.
    /// (`messages − messages_durable` are those taken but lost with the open chunk.)
    pub unrecorded: u64,
    /// View messages not made: a Foxglove encoding failed.
    pub encode_failures: u64,
    /// 1 when the file is written with `O_DIRECT`, 0 through the page cache.
    pub direct_io: u64,
    /// Flushes tried: the only times the file takes data.
    pub flushes: u64,
}

/// An open recording.
pub struct Recording {
    writer: Option<mcap::Writer<DirectFile>>,
    /// Message bytes written since the last flush.
    unflushed: u64,
    /// A flush is due when `unflushed` reaches this.
    flush_bytes: u64,
    path: PathBuf,
    failure: Option<String>,
    /// The next MCAP `sequence` of each channel, by channel id.
    sequence: BTreeMap<u16, u32>,
    counts: FileCounts,
    /// Scratch for encoding view messages.
    buf: Vec<u8>,
}

impl std::fmt::Debug for Recording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recording")
            .field("path", &self.path)
            .field("failure", &self.failure)
            .field("counts", &self.counts)
            .finish_non_exhaustive()
    }
}

impl Recording {
    /// Creates the file (refusing an existing one unless `overwrite`) and writes the MCAP
    /// header. zstd compresses on the calling thread: the recorder's loop is not the hot path,
    /// and one thread keeps its cost in one place (its CPU in the run summary).
    pub fn create(path: &Path, options: &FileOptions) -> Result<Self> {
        let mut open = std::fs::OpenOptions::new();
        open.write(true);
        if options.overwrite {
            open.create(true).truncate(true);
        } else {
            open.create_new(true);
        }
        let file =
            DirectFile::open(path, &open, WRITE_BUFFER, options.direct_io).with_context(|| {
                if path.exists() && !options.overwrite {
                    format!(
                        "{} exists: a recording is never overwritten (set `overwrite = true` to \
                     replace it)",
                        path.display()
                    )
                } else {
                    format!("creating the recording {}", path.display())
                }
            })?;
        let direct = file.direct();
        let writer = mcap::WriteOptions::new()
            .compression(match options.compression {
                Compression::Zstd => Some(mcap::Compression::Zstd),
                Compression::None => None,
            })
            .compression_level(options.zstd_level)
            .compression_threads(0)
            .chunk_size(Some(options.chunk_bytes))
            // The writer builds each chunk in the file's buffer and goes back to fill in its
            // header; nothing reaches the file but at a flush (`DirectFile`), so a killed
            // recorder leaves only whole chunks.
            .profile("")
            .library(concat!("emtrack-recorder ", env!("CARGO_PKG_VERSION")))
            .create(file)
            .with_context(|| format!("writing the MCAP header of {}", path.display()))?;
        Ok(Self {
            writer: Some(writer),
            unflushed: 0,
            flush_bytes: FLUSH_BYTES.max(options.chunk_bytes),
            path: path.to_owned(),
            failure: None,
            sequence: BTreeMap::new(),
            counts: FileCounts {
                direct_io: u64::from(direct),
                ..FileCounts::default()
            },
            buf: Vec::new(),
        })
    }

    /// Where it is written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What it has taken.
    pub fn counts(&self) -> FileCounts {
        self.counts
    }

    /// Why the recording ended early, if it did.
    pub fn failure(&self) -> Option<&str> {
        self.failure.as_deref()
    }

    /// Adds a channel; a failure ends the recording (and the channel is 0, whose messages
    /// are counted unrecorded).
    fn add_channel(
        &mut self,
        topic: &str,
        schema: (&str, &str, &[u8]),
        message_encoding: &str,
    ) -> u16 {
        let Some(writer) = self.writer.as_mut() else {
            return 0;
        };
        let added = writer
            .add_schema(schema.0, schema.1, schema.2)
            .and_then(|id| writer.add_channel(id, topic, message_encoding, &BTreeMap::new()));
        match added {
            Ok(id) => {
                self.sequence.insert(id, 0);
                id
            }
            Err(e) => {
                self.fail(format!("adding the channel {topic}: {}", chain(e)));
                0
            }
        }
    }

    /// A channel of emtrack's own `T` (or, with `trailing`, `T` followed by a variable-length
    /// payload: a frame's pixels), schema `emtrack.<name>.v<VERSION>`, whose schema data says
    /// where its layout is defined.
    pub fn native_channel<T: Pod>(
        &mut self,
        topic: &str,
        name: &str,
        trailing: Option<&str>,
    ) -> u16 {
        let schema_name = format!("emtrack.{name}.v{}", emtrack_msgs::VERSION);
        let mut layout = serde_json::json!({
            "type": format!("emtrack::{name}"),
            "layout_version": emtrack_msgs::VERSION,
            "size": std::mem::size_of::<T>(),
            "align": std::mem::align_of::<T>(),
            "byte_order": "little-endian",
            "defined_in": "docs/messages.md",
        });
        if let Some(t) = trailing {
            layout["followed_by"] = t.into();
        }
        let data = layout.to_string();
        self.add_channel(
            topic,
            (&schema_name, NATIVE_ENCODING, data.as_bytes()),
            NATIVE_ENCODING,
        )
    }

    /// A channel of a Foxglove well-known schema `T` (protobuf, with its descriptor set).
    pub fn view_channel<T: Encode>(&mut self, topic: &str) -> u16 {
        match T::get_schema() {
            Some(schema) => self.add_channel(
                topic,
                (&schema.name, &schema.encoding, &schema.data),
                &T::get_message_encoding(),
            ),
            None => {
                self.fail(format!("{topic}: the Foxglove type has no schema"));
                0
            }
        }
    }

    /// Metadata record `name` (written at once; a failure ends the recording).
    pub fn metadata(&mut self, name: &str, values: BTreeMap<String, String>) {
        let Some(writer) = self.writer.as_mut() else {
            return;
        };
        let metadata = mcap::records::Metadata {
            name: name.into(),
            metadata: values,
        };
        if let Err(e) = writer.write_metadata(&metadata) {
            self.fail(format!("writing the metadata {name}: {}", chain(e)));
        }
    }

    /// Writes one message: `log_time` is when the recorder received it, `publish_time` the
    /// message's own stamp (both CLOCK_MONOTONIC ns). After a failure it only counts.
    pub fn write(&mut self, channel: u16, log_time: u64, publish_time: u64, parts: &[&[u8]]) {
        let Some(writer) = self.writer.as_mut() else {
            self.counts.unrecorded += 1;
            return;
        };
        let sequence = self.sequence.entry(channel).or_insert(0);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: *sequence,
            log_time,
            publish_time,
        };
        *sequence = sequence.wrapping_add(1);
        let bytes: usize = parts.iter().map(|p| p.len()).sum();
        let result = if let [one] = parts {
            writer.write_to_known_channel(&header, one)
        } else {
            self.buf.clear();
            for p in parts {
                self.buf.extend_from_slice(p);
            }
            writer.write_to_known_channel(&header, &self.buf)
        };
        match result {
            Ok(()) => {
                self.counts.messages += 1;
                self.unflushed += bytes as u64;
                if self.unflushed >= self.flush_bytes {
                    self.flush();
                }
            }
            Err(e) => {
                self.counts.unrecorded += 1;
                self.fail(format!("writing a message: {}", chain(e)));
            }
        }
    }

    /// Encodes `message` (a Foxglove schema) and writes it.
    pub fn write_view<T: Encode>(
        &mut self,
        channel: u16,
        log_time: u64,
        publish_time: u64,
        message: &T,
    ) {
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        if let Some(n) = message.encoded_len() {
            buf.reserve(n);
        }
        match message.encode(&mut buf) {
            Ok(()) => self.write(channel, log_time, publish_time, &[&buf]),
            Err(_) => self.counts.encode_failures += 1,
        }
        self.buf = buf;
    }

    /// Makes everything written so far durable against a kill of this process: finishes the
    /// open chunk and hands the file's buffer to the kernel.
    pub fn flush(&mut self) {
        let Some(writer) = self.writer.as_mut() else {
            return;
        };
        self.unflushed = 0;
        self.counts.flushes += 1;
        match writer.flush() {
            Ok(()) => self.counts.messages_durable = self.counts.messages,
            Err(e) => self.fail(format!("flushing: {}", chain(e))),
        }
    }

    /// Writes the summary and footer (a clean stop): readers then seek by index.
    pub fn finish(&mut self) -> Result<()> {
        let Some(mut writer) = self.writer.take() else {
            return match &self.failure {
                Some(f) => Err(anyhow::anyhow!("the recording ended early: {f}")),
                None => Ok(()),
            };
        };
        writer
            .finish()
            .map_err(|e| anyhow::anyhow!("finishing {}: {}", self.path.display(), chain(e)))?;
        // `finish` flushed the chunk and the summary into the file's buffer; its last block
        // and the file's exact length follow.
        writer
            .into_inner()
            .finish()
            .map_err(|e| anyhow::anyhow!("finishing {}: {e}", self.path.display()))?;
        self.counts.messages_durable = self.counts.messages;
        Ok(())
    }

    fn fail(&mut self, why: String) {
        self.counts.write_failures += 1;
        tracing::error!(
            path = %self.path.display(),
            "the recording ended: {why}; the pipeline goes on, and what is not recorded is counted"
        );
        self.failure = Some(why);
        // Closed without its summary (`Writer`'s drop would try to finish a file whose last
        // write failed): the file keeps every complete chunk before the failure, and what the
        // buffer still holds goes after them if the file takes it (a size limit, not a full
        // disk).
        if let Some(writer) = self.writer.take() {
            self.counts.flushes += 1;
            let _ = std::io::Write::flush(&mut writer.into_inner());
        }
    }
}
