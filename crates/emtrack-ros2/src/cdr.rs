//! CDR as ROS 2 puts it on the wire: the 4-byte encapsulation header `00 01 00 00` (plain CDR,
//! little-endian), then the fields in declaration order, each primitive aligned to its own size
//! counted from the end of that header, strings as a `u32` length that includes the terminating
//! NUL, sequences as a `u32` count, fixed arrays without one.

use thiserror::Error;

/// The encapsulation header of little-endian plain CDR (`CDR_LE`).
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// The longest string or sequence a decoder accepts: a length field past the sample's end is
/// refused anyway, this only bounds what a well-formed but absurd sample may allocate.
pub const MAX_LENGTH: usize = 1 << 20;

/// Why a sample does not decode.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CdrError {
    /// Shorter than its encapsulation header, or than a field needs.
    #[error("CDR sample ends at byte {len}, a field needs {needed} bytes from {at}")]
    Truncated {
        /// Sample length.
        len: usize,
        /// Where the field starts (after the header's 4 bytes).
        at: usize,
        /// Bytes it needs.
        needed: usize,
    },
    /// Not little-endian plain CDR.
    #[error("CDR encapsulation {0:02x?}: only little-endian plain CDR (00 01 00 00) is read")]
    Encapsulation([u8; 4]),
    /// A string without its terminating NUL, or not UTF-8.
    #[error("CDR string at byte {0} is not NUL-terminated UTF-8")]
    BadString(usize),
    /// A length beyond [`MAX_LENGTH`].
    #[error("CDR length {0} exceeds the limit of {MAX_LENGTH}")]
    TooLong(usize),
    /// Bytes left after the message's last field.
    #[error("{0} bytes after the message's last field")]
    Trailing(usize),
}

/// Builds one CDR sample.
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    /// A sample holding only its encapsulation header.
    pub fn new() -> Self {
        let mut buf = Vec::with_capacity(512);
        buf.extend_from_slice(&CDR_LE);
        Self { buf }
    }

    fn align(&mut self, n: usize) {
        let body = self.buf.len() - CDR_LE.len();
        let pad = (n - body % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// A `uint8`/`byte`/`bool`.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    /// An `int32`.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// A `uint32` (also a sequence's count).
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// A `float64`.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// A `float64[N]`.
    pub fn f64s(&mut self, vs: &[f64]) {
        for &v in vs {
            self.f64(v);
        }
    }
    /// A `string`.
    pub fn string(&mut self, s: &str) {
        self.u32(u32::try_from(s.len() + 1).unwrap_or(u32::MAX));
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }
    /// The count of a sequence whose elements follow.
    pub fn count(&mut self, n: usize) {
        self.u32(u32::try_from(n).unwrap_or(u32::MAX));
    }
    /// The sample.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Reads one CDR sample, every read bounds-checked.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    at: usize,
}

impl<'a> CdrReader<'a> {
    /// A reader past the encapsulation header, which must be little-endian plain CDR.
    pub fn new(sample: &'a [u8]) -> Result<Self, CdrError> {
        let header: [u8; 4] =
            sample
                .get(..4)
                .and_then(|h| h.try_into().ok())
                .ok_or(CdrError::Truncated {
                    len: sample.len(),
                    at: 0,
                    needed: 4,
                })?;
        // The options bytes (2..4) carry XCDR padding hints that plain CDR does not use.
        if header[..2] != CDR_LE[..2] {
            return Err(CdrError::Encapsulation(header));
        }
        Ok(Self {
            buf: &sample[4..],
            at: 0,
        })
    }

    fn take(&mut self, n: usize, align: usize) -> Result<&'a [u8], CdrError> {
        let start = self.at.div_ceil(align) * align;
        let end = start
            .checked_add(n)
            .filter(|&e| e <= self.buf.len())
            .ok_or(CdrError::Truncated {
                len: self.buf.len() + 4,
                at: start + 4,
                needed: n,
            })?;
        self.at = end;
        Ok(&self.buf[start..end])
    }

    /// A `uint8`/`byte`.
    pub fn u8(&mut self) -> Result<u8, CdrError> {
        Ok(self.take(1, 1)?[0])
    }
    /// An `int32`.
    pub fn i32(&mut self) -> Result<i32, CdrError> {
        let b = self.take(4, 4)?;
        Ok(i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    /// A `uint32`.
    pub fn u32(&mut self) -> Result<u32, CdrError> {
        let b = self.take(4, 4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    /// A `float64`.
    pub fn f64(&mut self) -> Result<f64, CdrError> {
        let b = self.take(8, 8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(f64::from_le_bytes(a))
    }
    /// A `string`.
    pub fn string(&mut self) -> Result<String, CdrError> {
        let len = self.u32()? as usize;
        if len > MAX_LENGTH {
            return Err(CdrError::TooLong(len));
        }
        let at = self.at + 4;
        let bytes = self.take(len, 1)?;
        match bytes.split_last() {
            Some((0, text)) => std::str::from_utf8(text)
                .map(str::to_owned)
                .map_err(|_| CdrError::BadString(at)),
            _ => Err(CdrError::BadString(at)),
        }
    }
    /// Checks that the message used the whole sample (a sample of another type usually does
    /// not: a reader that ignored the rest would accept it).
    pub fn finish(self) -> Result<(), CdrError> {
        // Up to 7 bytes of padding may follow (some writers pad a sample to 4 or 8 bytes).
        let rest = self.buf.len() - self.at;
        if rest >= 8 || self.buf[self.at..].iter().any(|&b| b != 0) {
            return Err(CdrError::Trailing(rest));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_string_is_laid_out_as_ros_2_serialises_it() {
        // rosbags serialises std_msgs/String "hello" as 00 01 00 00 06 00 00 00 "hello" 00.
        let mut w = CdrWriter::new();
        w.string("hello");
        assert_eq!(
            w.finish(),
            [0, 1, 0, 0, 6, 0, 0, 0, b'h', b'e', b'l', b'l', b'o', 0]
        );
    }

    #[test]
    fn alignment_counts_from_the_end_of_the_encapsulation_header() {
        let mut w = CdrWriter::new();
        w.u8(7);
        w.f64(1.5);
        let bytes = w.finish();
        // 4 header bytes, the u8, 7 padding bytes, then the f64 at body offset 8.
        assert_eq!(bytes.len(), 4 + 16);
        assert_eq!(&bytes[4..12], &[7, 0, 0, 0, 0, 0, 0, 0]);
        let mut r = CdrReader::new(&bytes).expect("header");
        assert_eq!(r.u8(), Ok(7));
        assert_eq!(r.f64(), Ok(1.5));
        assert_eq!(r.finish(), Ok(()));
    }

    #[test]
    fn malformed_samples_are_refused_with_the_reason() {
        assert!(matches!(
            CdrReader::new(&[0, 1]),
            Err(CdrError::Truncated { .. })
        ));
        assert!(matches!(
            CdrReader::new(&[0, 0, 0, 0, 1, 2, 3, 4]),
            Err(CdrError::Encapsulation(_))
        ));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 1, 2]).expect("header");
        assert!(matches!(r.f64(), Err(CdrError::Truncated { .. })));
        // A length past the end, a length beyond the limit, a missing NUL, bad UTF-8.
        let mut r = CdrReader::new(&[0, 1, 0, 0, 200, 0, 0, 0, b'a', 0]).expect("header");
        assert!(matches!(r.string(), Err(CdrError::Truncated { .. })));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 0xff, 0xff, 0xff, 0x7f]).expect("header");
        assert!(matches!(r.string(), Err(CdrError::TooLong(_))));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 2, 0, 0, 0, b'a', b'b']).expect("header");
        assert_eq!(r.string(), Err(CdrError::BadString(8)));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 2, 0, 0, 0, 0xff, 0]).expect("header");
        assert_eq!(r.string(), Err(CdrError::BadString(8)));
        // Bytes after the last field.
        let r = CdrReader::new(&[0, 1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0]).expect("header");
        assert_eq!(r.finish(), Err(CdrError::Trailing(9)));
    }
}
