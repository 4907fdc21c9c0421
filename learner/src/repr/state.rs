//! The byte format of a representation's training state ([`Representation::state_to_bytes`]),
//! shared by the implementations.
//!
//! Little-endian: an 8-byte magic naming the representation (`b"ACRREPR\0"`, `b"IDREPR\0\0"`),
//! a `u32` format version, the representation's fields in its own order (`u64` lengths before
//! every variable-length part), then a `u64` FNV-1a checksum of every byte before it. The
//! checksum and the magic are checked before anything is parsed.
//!
//! [`Representation::state_to_bytes`]: super::Representation::state_to_bytes

use super::ReprError;

/// 64-bit FNV-1a.
pub(crate) fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Appends fields; [`StateWriter::finish`] adds the checksum.
pub(crate) struct StateWriter(Vec<u8>);

impl StateWriter {
    pub(crate) fn new(magic: &[u8; 8], version: u32) -> Self {
        let mut out = Vec::new();
        out.extend_from_slice(magic);
        out.extend_from_slice(&version.to_le_bytes());
        Self(out)
    }
    pub(crate) fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn i32(&mut self, v: i32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn bytes(&mut self, v: &[u8]) {
        self.u64(v.len() as u64);
        self.0.extend_from_slice(v);
    }
    pub(crate) fn f32s(&mut self, v: &[f32]) {
        self.u64(v.len() as u64);
        self.0.reserve(4 * v.len());
        for x in v {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
    }
    pub(crate) fn finish(mut self) -> Vec<u8> {
        let sum = fnv1a(&self.0);
        self.u64(sum);
        self.0
    }
}

/// Reads fields front to back; running out of bytes is an error, never a panic.
pub(crate) struct StateReader<'a> {
    bytes: &'a [u8],
    at: usize,
}

pub(crate) fn bad(what: &'static str, expected: impl Into<String>, found: impl Into<String>) -> ReprError {
    ReprError::State { what, expected: expected.into(), found: found.into() }
}

impl<'a> StateReader<'a> {
    /// Checks the magic, the checksum and the version; `name` says what the magic stands for.
    pub(crate) fn open(bytes: &'a [u8], magic: &[u8; 8], version: u32, name: &str) -> Result<Self, ReprError> {
        if bytes.len() < 20 || &bytes[..8] != magic {
            let found = bytes.get(..8).map_or_else(|| format!("{} bytes", bytes.len()), |m| format!("{m:?}"));
            return Err(bad("magic", format!("{magic:?} ({name})"), found));
        }
        let body = &bytes[..bytes.len() - 8];
        let stored = u64::from_le_bytes(bytes[bytes.len() - 8..].try_into().expect("8 bytes"));
        let computed = fnv1a(body);
        if computed != stored {
            return Err(bad("checksum", format!("{stored:#018x}"), format!("{computed:#018x} (the state is damaged)")));
        }
        let found = u32::from_le_bytes(body[8..12].try_into().expect("4 bytes"));
        if found != version {
            return Err(bad("format version", version.to_string(), found.to_string()));
        }
        Ok(Self { bytes: body, at: 12 })
    }
    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], ReprError> {
        if self.bytes.len() - self.at < n {
            return Err(bad(what, format!("{n} more bytes"), (self.bytes.len() - self.at).to_string()));
        }
        let out = &self.bytes[self.at..self.at + n];
        self.at += n;
        Ok(out)
    }
    pub(crate) fn u64(&mut self, what: &'static str) -> Result<u64, ReprError> {
        Ok(u64::from_le_bytes(self.take(8, what)?.try_into().expect("8 bytes")))
    }
    pub(crate) fn i32(&mut self, what: &'static str) -> Result<i32, ReprError> {
        Ok(i32::from_le_bytes(self.take(4, what)?.try_into().expect("4 bytes")))
    }
    pub(crate) fn bytes(&mut self, what: &'static str) -> Result<&'a [u8], ReprError> {
        let n = self.u64(what)? as usize;
        self.take(n, what)
    }
    pub(crate) fn f32s(&mut self, what: &'static str) -> Result<Vec<f32>, ReprError> {
        let n = self.u64(what)? as usize;
        let raw = self.take(n.checked_mul(4).ok_or_else(|| bad(what, "a sane length", n.to_string()))?, what)?;
        Ok(raw.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes"))).collect())
    }
    /// Fails unless every byte was read.
    pub(crate) fn end(&self) -> Result<(), ReprError> {
        if self.at == self.bytes.len() {
            Ok(())
        } else {
            Err(bad("length", format!("{} bytes", self.at + 8), format!("{} bytes", self.bytes.len() + 8)))
        }
    }
}
