//! Reading a recording back: emtrack's native channels, decoded and checked, streamed from the
//! file (memory follows the largest chunk, not the file). A file without its footer (a killed
//! recorder) is read up to its last complete chunk and says where it stopped.

use std::collections::BTreeMap;
use std::io::BufReader;
use std::path::Path;

use anyhow::{Context, Result, bail};
use bytemuck::Pod;
use emtrack_msgs::{
    Estimate, FrameHeader, Measurement, SensorPose, Truth, VERSION, VelocityCommand,
};

/// The native streams of a recording, in file order per stream.
#[derive(Debug, Default)]
pub struct Flight {
    /// Sensor poses.
    pub poses: Vec<SensorPose>,
    /// Measurements.
    pub measurements: Vec<Measurement>,
    /// Estimates.
    pub estimates: Vec<Estimate>,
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
            "Truth" => decode(data, |t: &Truth| t.version).map(|t| flight.truths.push(t)),
            "VelocityCommand" => {
                decode(data, |c: &VelocityCommand| c.version).map(|c| flight.commands.push(c))
            }
            "Frame" => match data.get(..std::mem::size_of::<FrameHeader>()) {
                Some(h) => decode(h, |h: &FrameHeader| h.version).map(|_| flight.frames += 1),
                None => Err(format!("{} bytes, shorter than a FrameHeader", data.len())),
            },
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
