//! Reading a flight recording back (the MCAP files of `services/recorder`): emtrack's native
//! channels, decoded and checked, streamed from the file (memory follows the largest chunk, not
//! the file); the frames with their pixels, streamed for a replay; and the file's metadata (the
//! run's config, the clock). A file without its footer (a killed recorder) is read up to its last
//! complete chunk and says where it stopped.
//!
//! A crate of its own so that what reads a recording (the replay's camera, `emtrack report`)
//! needs only `mcap` and the message layouts, not the recorder's Foxglove encoders.

#![forbid(unsafe_code)]

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use bytemuck::Pod;
use emtrack_msgs::{
    Estimate, EstimatorInput, FrameHeader, Measurement, SensorPose, Truth, VERSION,
    VelocityCommand, pixel_format,
};

/// Name of the metadata record holding the run's configuration: `path` (the config file the
/// run was started from, absolute) and `toml` (its text as it was then).
pub const RUN_CONFIG_METADATA: &str = "emtrack.run_config";
/// Name of the metadata record describing the stamps and names (`clock`, `namespace`,
/// `sensor`, `target`, ...).
pub const RUN_METADATA: &str = "emtrack";

/// The native streams of a recording, in file order per stream.
#[derive(Debug, Default)]
pub struct Flight {
    /// Sensor poses.
    pub poses: Vec<SensorPose>,
    /// Measurements.
    pub measurements: Vec<Measurement>,
    /// Estimates.
    pub estimates: Vec<Estimate>,
    /// What the estimator consumed for each estimate, in its order.
    pub inputs: Vec<EstimatorInput>,
    /// Simulation truth.
    pub truths: Vec<Truth>,
    /// Velocity commands.
    pub commands: Vec<VelocityCommand>,
    /// Native frames read (their pixels are not kept).
    pub frames: u64,
    /// Every message read, of every channel.
    pub messages: u64,
    /// Native messages refused, by reason (another layout version, a wrong size).
    pub rejected: BTreeMap<String, u64>,
    /// Why reading stopped before the end of a complete file (a truncated file), if it did.
    pub truncated: Option<String>,
}

/// The emtrack type a native schema name (`emtrack.<Type>.v<version>`) stands for, or why it
/// cannot be read.
fn native_type(schema: &str) -> Option<std::result::Result<&str, String>> {
    let rest = schema.strip_prefix("emtrack.")?;
    let (name, version) = rest.rsplit_once(".v")?;
    Some(match version.parse::<u32>() {
        Ok(v) if v == VERSION => Ok(name),
        Ok(v) => Err(format!("layout version {v} (this build reads {VERSION})")),
        Err(_) => Err(format!("schema {schema}")),
    })
}

/// `T` from a native message of exactly its size and of this layout version.
fn decode<T: Pod>(data: &[u8], version: impl Fn(&T) -> u32) -> std::result::Result<T, String> {
    if data.len() != std::mem::size_of::<T>() {
        return Err(format!(
            "{} bytes, not {}",
            data.len(),
            std::mem::size_of::<T>()
        ));
    }
    let value: T = bytemuck::pod_read_unaligned(data);
    match version(&value) {
        VERSION => Ok(value),
        v => Err(format!("message version {v}")),
    }
}

/// Reads the native channels of the recording at `path`. An error only when the file cannot be
/// opened or holds no MCAP at all; a file that ends early is read up to where it breaks.
pub fn read(path: &Path) -> Result<Flight> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut flight = Flight::default();
    for message in mcap::io::MessageReader::new(BufReader::with_capacity(1 << 20, file)) {
        let m = match message {
            Ok(m) => m,
            Err(e) if flight.messages == 0 => {
                bail!(
                    "{} is not a readable MCAP file: {:#}",
                    path.display(),
                    anyhow::Error::from(e)
                )
            }
            Err(e) => {
                flight.truncated = Some(format!("{:#}", anyhow::Error::from(e)));
                break;
            }
        };
        flight.messages += 1;
        let Some(schema) = m.channel.schema.as_ref() else {
            continue;
        };
        let name = match native_type(&schema.name) {
            None => continue,
            Some(Ok(name)) => name,
            Some(Err(why)) => {
                *flight
                    .rejected
                    .entry(format!("{}: {why}", m.channel.topic))
                    .or_default() += 1;
                continue;
            }
        };
        let data = &m.data[..];
        let decoded = match name {
            "SensorPose" => decode(data, |p: &SensorPose| p.version).map(|p| flight.poses.push(p)),
            "Measurement" => {
                decode(data, |x: &Measurement| x.version).map(|x| flight.measurements.push(x))
            }
            "Estimate" => decode(data, |e: &Estimate| e.version).map(|e| flight.estimates.push(e)),
            "EstimatorInput" => {
                decode(data, |i: &EstimatorInput| i.version).map(|i| flight.inputs.push(i))
            }
            "Truth" => decode(data, |t: &Truth| t.version).map(|t| flight.truths.push(t)),
            "VelocityCommand" => {
                decode(data, |c: &VelocityCommand| c.version).map(|c| flight.commands.push(c))
            }
            "Frame" => frame(data).map(|_| flight.frames += 1),
            other => Err(format!("unknown type {other}")),
        };
        if let Err(why) = decoded {
            *flight
                .rejected
                .entry(format!("{}: {why}", m.channel.topic))
                .or_default() += 1;
        }
    }
    Ok(flight)
}

/// A native frame's header and pixels, checked: the header of this version, a pixel format
/// this build knows, and at least `stride × height` bytes of pixels, rows wide enough.
fn frame(data: &[u8]) -> std::result::Result<(FrameHeader, &[u8]), String> {
    let size = std::mem::size_of::<FrameHeader>();
    let Some(h) = data.get(..size) else {
        return Err(format!("{} bytes, shorter than a FrameHeader", data.len()));
    };
    let header = decode(h, |h: &FrameHeader| h.version)?;
    let pixels = &data[size..];
    let Some(bpp) = pixel_format::bytes_per_pixel(header.pixel_format) else {
        return Err(format!("pixel format {}", header.pixel_format));
    };
    let (stride, height) = (header.stride as usize, header.height as usize);
    if stride < header.width as usize * bpp || pixels.len() < stride * height {
        return Err(format!(
            "{}×{} frame, stride {}, with {} bytes of pixels",
            header.width,
            header.height,
            header.stride,
            pixels.len()
        ));
    }
    Ok((header, &pixels[..stride * height]))
}

/// The native frames of a recording with their pixels, streamed in file order (the camera's
/// order): one frame in memory at a time, whatever the file's length. A frame that does not
/// check is skipped and counted; a file that ends early ends the stream, saying why.
pub struct Frames {
    messages: mcap::io::MessageReader<BufReader<File>>,
    /// Native frames skipped, by reason.
    pub rejected: BTreeMap<String, u64>,
    /// Why the stream ended before the end of a complete file, if it did.
    pub truncated: Option<String>,
    /// Messages read so far, of every channel.
    read: u64,
}

/// Opens the frames of the recording at `path`.
pub fn frames(path: &Path) -> Result<Frames> {
    let file = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    Ok(Frames {
        messages: mcap::io::MessageReader::new(BufReader::with_capacity(1 << 20, file)),
        rejected: BTreeMap::new(),
        truncated: None,
        read: 0,
    })
}

/// The frames of the recording at `path` and the first of them (which sets a replay's frame
/// size), reading no further than that frame: an error, with the reason, when the file is not
/// MCAP or holds no readable native frame (recorded with `frames = false`).
pub fn first_frame(path: &Path) -> Result<(Frames, (FrameHeader, FramePixels))> {
    let mut frames = frames(path)?;
    if let Some(first) = frames.next() {
        return Ok((frames, first));
    }
    if let (0, Some(why)) = (frames.read, &frames.truncated) {
        bail!("{} is not a readable MCAP file: {why}", path.display());
    }
    bail!(
        "{} holds no native frames (recorded with `frames = false`?{}{}): a replay runs the \
         detector on the frames",
        path.display(),
        frames
            .truncated
            .as_ref()
            .map_or(String::new(), |why| format!("; reading stopped: {why}")),
        if frames.rejected.is_empty() {
            String::new()
        } else {
            format!("; refused: {:?}", frames.rejected)
        },
    )
}

/// A frame's pixels, in the message they were read with (no copy).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FramePixels {
    message: Vec<u8>,
    start: usize,
    len: usize,
}

impl std::ops::Deref for FramePixels {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        &self.message[self.start..self.start + self.len]
    }
}

impl Iterator for Frames {
    type Item = (FrameHeader, FramePixels);

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            let m = match self.messages.next()? {
                Ok(m) => {
                    self.read += 1;
                    m
                }
                Err(e) => {
                    self.truncated = Some(format!("{:#}", anyhow::Error::from(e)));
                    return None;
                }
            };
            let is_frame = m
                .channel
                .schema
                .as_ref()
                .is_some_and(|s| matches!(native_type(&s.name), Some(Ok("Frame"))));
            if !is_frame {
                continue;
            }
            let checked = frame(&m.data).map(|(h, px)| (h, px.len()));
            match checked {
                Ok((header, len)) => {
                    let pixels = FramePixels {
                        message: m.data.into_owned(),
                        start: std::mem::size_of::<FrameHeader>(),
                        len,
                    };
                    return Some((header, pixels));
                }
                Err(why) => {
                    *self
                        .rejected
                        .entry(format!("{}: {why}", m.channel.topic))
                        .or_default() += 1;
                }
            }
        }
    }
}

/// The metadata records of the recording at `path`, by name (the chunks are skipped, not
/// decompressed). A file that ends early gives what came before the break.
pub fn metadata(path: &Path) -> Result<BTreeMap<String, BTreeMap<String, String>>> {
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mut file = BufReader::with_capacity(
        1 << 20,
        File::open(path).with_context(|| format!("opening {}", path.display()))?,
    );
    let mut reader =
        LinearReader::new_with_options(LinearReaderOptions::default().with_emit_chunks(true));
    let mut found = BTreeMap::new();
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let n = file
                    .read(reader.insert(need))
                    .with_context(|| format!("reading {}", path.display()))?;
                reader.notify_read(n);
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                if let Ok(mcap::records::Record::Metadata(m)) = mcap::parse_record(opcode, data) {
                    found.insert(m.name, m.metadata);
                }
            }
            // A truncated file: what came before the break stands.
            Err(_) => break,
        }
    }
    Ok(found)
}

/// The run's configuration as the recording holds it ([`RUN_CONFIG_METADATA`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedConfig {
    /// The file the run was started from.
    pub path: PathBuf,
    /// Its text when the recorder started.
    pub toml: String,
}

/// The recorded run config of the recording at `path`, if it holds one.
pub fn run_config(path: &Path) -> Result<Option<RecordedConfig>> {
    let mut all = metadata(path)?;
    Ok(all.remove(RUN_CONFIG_METADATA).and_then(|mut m| {
        Some(RecordedConfig {
            path: PathBuf::from(m.remove("path")?),
            toml: m.remove("toml")?,
        })
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schema_names_say_type_and_layout_version() {
        assert_eq!(native_type("emtrack.Estimate.v3"), Some(Ok("Estimate")));
        assert!(
            matches!(native_type("emtrack.Estimate.v2"), Some(Err(e)) if e.contains("version 2"))
        );
        assert_eq!(native_type("foxglove.RawImage"), None);
        assert!(native_type("emtrack.Estimate.vX").is_some_and(|r| r.is_err()));
    }

    #[test]
    fn a_message_of_another_size_or_version_is_refused() {
        let pose = SensorPose::new(5, [1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0]);
        let bytes = bytemuck::bytes_of(&pose);
        assert_eq!(decode(bytes, |p: &SensorPose| p.version), Ok(pose));
        assert!(decode(&bytes[..79], |p: &SensorPose| p.version).is_err());
        let old = SensorPose { version: 2, ..pose };
        assert_eq!(
            decode(bytemuck::bytes_of(&old), |p: &SensorPose| p.version),
            Err("message version 2".into())
        );
    }
}
