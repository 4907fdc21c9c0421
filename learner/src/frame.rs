//! The one byte format of the learner's files and states: checkpoints, replay buffers, the TD3
//! state and the representation states are all frames, differing only in their magic, their
//! format version and the sections they hold.
//!
//! # Layout (little-endian)
//! ```text
//! header   12 bytes   magic [u8; 8] (names the kind)   format version u32 (per kind)
//! section  9 + n      tag u8   payload length n u64   payload (n bytes)
//! …                   as many sections as the kind has, in its fixed order
//! trailer  20 bytes   b"ACREND\0\0"   length of the whole frame u64   CRC-32 u32
//! ```
//! The CRC-32 (IEEE, the `crc32fast` crate: zlib's and gzip's checksum) covers every byte before
//! it: header, sections, end marker and length. A section's tag says what its payload is:
//! - `1` structured: one value through serde and bincode 2 ([`bincode_config`]: fixed-width
//!   little-endian integers, so that a header's size does not depend on its values);
//! - `2` bytes: opaque (e.g. a whole nested frame, or UTF-8 text);
//! - `3` `f32`, `4` `u32`, `5` `u64`, `6` `u8`: a raw little-endian array, `n / size` values,
//!   written and read in 64 KiB blocks (tensors, parameters, replay columns).
//!
//! Structured sections are positional (bincode is not self-describing): adding, removing or
//! reordering a field of a struct written there changes the layout, and needs a new format
//! version of every kind that holds it (a reader of the old layout refuses the new one with a
//! [`FrameError::Layout`] naming the section, or the other way round). The one exception is
//! the configs inside the TD3 and ACR states, kept as JSON text in their heads: with their
//! `#[serde(default)]` a state then stays readable by a build that added a config field, as a
//! checkpoint's TOML config does.
//!
//! # Reading
//! [`FrameReader::open`] checks, in this order and before any section is parsed: the magic
//! (a foreign file), the format version (an older file's trailer may not even be a frame's, so
//! its version is what can be said about it), the trailer's end marker and length (a truncated
//! file, or one with bytes after its end), then the CRC over the whole frame (any other
//! damage). Only then are sections handed out, each checked for its tag and, for arrays read
//! into place, its exact length. So a caller that parses into temporaries and commits only
//! after [`FrameReader::finish`] never acts on a damaged file. A file is read twice (the check,
//! then the parse), both times in blocks: nothing holds the whole file in memory.
//!
//! Every error names the frame (`file`: a path or what the bytes are) and what was expected
//! and found; bad input is never a panic.

use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;

/// What a frame holds: its magic, its format version, and its name for errors.
#[derive(Debug, Clone, Copy)]
pub struct Kind {
    pub magic: [u8; 8],
    pub version: u32,
    /// With its article, for "not {name}": `"an ACR checkpoint"`.
    pub name: &'static str,
    /// Added to the refusal of an older format version: what to do instead (`""`: nothing).
    pub old_version_hint: &'static str,
}

/// Bytes of the header: magic and format version.
pub const HEADER_LEN: u64 = 12;
/// Bytes of a section's tag and length.
pub const SECTION_HEADER_LEN: u64 = 9;
/// Bytes of the trailer: end marker, length, CRC-32.
pub const TRAILER_LEN: u64 = 20;
/// The trailer's first 8 bytes.
pub const END_MARKER: [u8; 8] = *b"ACREND\0\0";
/// Longest structured section decoded (a few KB in practice).
const MAX_STRUCTURED: usize = 64 << 20;
/// Block size of array and checksum IO.
const BLOCK: usize = 64 << 10;

/// The bincode configuration of structured sections: bincode 2's standard configuration with
/// fixed-width integers (bincode 1's layout: every integer little-endian at its own width, a
/// length a `u64`), so that a header's bytes sit at fixed offsets whatever its values, and at
/// most 64 MiB decoded.
pub fn bincode_config() -> impl bincode::config::Config {
    bincode::config::standard().with_fixed_int_encoding().with_limit::<MAX_STRUCTURED>()
}

/// What a section's payload is (its first byte).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Tag {
    Structured = 1,
    Bytes = 2,
    F32 = 3,
    U32 = 4,
    U64 = 5,
    U8 = 6,
}

impl Tag {
    fn name(tag: u8) -> String {
        match tag {
            1 => "a structured (bincode) section".into(),
            2 => "a bytes section".into(),
            3 => "an f32 array".into(),
            4 => "a u32 array".into(),
            5 => "a u64 array".into(),
            6 => "a u8 array".into(),
            other => format!("a section of unknown tag {other}"),
        }
    }
}

/// A value of a raw array section.
trait Element: Copy + Default {
    const TAG: Tag;
    const SIZE: usize;
    fn put(self, out: &mut [u8]);
    fn get(bytes: &[u8]) -> Self;
}

macro_rules! element {
    ($t:ty, $tag:expr) => {
        impl Element for $t {
            const TAG: Tag = $tag;
            const SIZE: usize = std::mem::size_of::<$t>();
            fn put(self, out: &mut [u8]) {
                out.copy_from_slice(&self.to_le_bytes());
            }
            fn get(bytes: &[u8]) -> Self {
                <$t>::from_le_bytes(bytes.try_into().expect("a block holds whole values"))
            }
        }
    };
}
element!(f32, Tag::F32);
element!(u32, Tag::U32);
element!(u64, Tag::U64);
element!(u8, Tag::U8);

/// Why a frame cannot be read. Every variant names the frame (`file`).
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error("{file}: cannot read it: {source}")]
    Io {
        file: String,
        #[source]
        source: io::Error,
    },
    #[error("{file}: not {kind} (expected the magic {expected}, found {found})")]
    Magic { file: String, kind: &'static str, expected: String, found: String },
    #[error("{file}: format version {found} {}", version_advice(.found, .expected, .hint))]
    Version { file: String, found: u32, expected: u32, hint: &'static str },
    #[error("{file}: damaged: checksum mismatch: the trailer says CRC-32 {stored:#010x}, its {covered} bytes give {computed:#010x}")]
    Checksum { file: String, stored: u32, computed: u32, covered: u64 },
    #[error("{file}: damaged: {what}: expected {expected}, found {found}")]
    Damaged { file: String, what: String, expected: String, found: String },
    /// A well-formed frame whose sections are not what this build reads (a writer bug, or a
    /// layout changed without a new format version).
    #[error("{file}: section {index} ({what}): expected {expected}, found {found}")]
    Layout { file: String, index: usize, what: String, expected: String, found: String },
}

fn version_advice(found: &u32, expected: &u32, hint: &str) -> String {
    if found < expected {
        format!("is no longer read; this build reads version {expected}{hint}")
    } else {
        format!("is newer than this build, which reads version {expected}: use the build that wrote it")
    }
}

/// A magic as text: `"ACRCKPT\0"`.
fn show_magic(bytes: &[u8]) -> String {
    let text: String = bytes.iter().flat_map(|&b| std::ascii::escape_default(b)).map(char::from).collect();
    format!("\"{text}\"")
}

/// Writes a frame front to back through `W` (a file, a buffer), checksumming as it goes.
pub struct FrameWriter<W: Write> {
    inner: W,
    crc: crc32fast::Hasher,
    written: u64,
    block: Vec<u8>,
}

impl<W: Write> FrameWriter<W> {
    /// Writes the header of a `kind` frame.
    pub fn new(inner: W, kind: &Kind) -> io::Result<Self> {
        let mut w = Self { inner, crc: crc32fast::Hasher::new(), written: 0, block: Vec::new() };
        w.raw(&kind.magic)?;
        w.raw(&kind.version.to_le_bytes())?;
        Ok(w)
    }

    fn raw(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.inner.write_all(bytes)?;
        self.crc.update(bytes);
        self.written += bytes.len() as u64;
        Ok(())
    }

    fn section_header(&mut self, tag: Tag, len: u64) -> io::Result<()> {
        let mut h = [0u8; SECTION_HEADER_LEN as usize];
        h[0] = tag as u8;
        h[1..].copy_from_slice(&len.to_le_bytes());
        self.raw(&h)
    }

    /// A structured section: `value` through serde and bincode ([`bincode_config`]).
    pub fn structured<T: Serialize + ?Sized>(&mut self, value: &T) -> io::Result<()> {
        let bytes = bincode::serde::encode_to_vec(value, bincode_config()).map_err(io::Error::other)?;
        self.section_header(Tag::Structured, bytes.len() as u64)?;
        self.raw(&bytes)
    }

    /// An opaque bytes section.
    pub fn bytes(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.section_header(Tag::Bytes, bytes.len() as u64)?;
        self.raw(bytes)
    }

    fn array<E: Element>(&mut self, parts: &[&[E]]) -> io::Result<()> {
        let n: usize = parts.iter().map(|p| p.len()).sum();
        self.section_header(E::TAG, (n * E::SIZE) as u64)?;
        let mut block = std::mem::take(&mut self.block);
        block.resize(BLOCK, 0);
        for part in parts {
            for values in part.chunks(BLOCK / E::SIZE) {
                let bytes = &mut block[..values.len() * E::SIZE];
                for (out, v) in bytes.chunks_exact_mut(E::SIZE).zip(values) {
                    v.put(out);
                }
                self.raw(bytes)?;
            }
        }
        self.block = block;
        Ok(())
    }

    /// One `f32` array section holding `parts` one after the other.
    pub fn f32s(&mut self, parts: &[&[f32]]) -> io::Result<()> {
        self.array(parts)
    }

    /// One `u32` array section holding `parts` one after the other.
    pub fn u32s(&mut self, parts: &[&[u32]]) -> io::Result<()> {
        self.array(parts)
    }

    /// One `u64` array section holding `parts` one after the other.
    pub fn u64s(&mut self, parts: &[&[u64]]) -> io::Result<()> {
        self.array(parts)
    }

    /// One `u8` array section holding `parts` one after the other.
    pub fn u8s(&mut self, parts: &[&[u8]]) -> io::Result<()> {
        self.array(parts)
    }

    /// Writes the trailer and flushes; returns the writer and the frame's length in bytes.
    pub fn finish(mut self) -> io::Result<(W, u64)> {
        let total = self.written + TRAILER_LEN;
        self.raw(&END_MARKER)?;
        self.raw(&total.to_le_bytes())?;
        let crc = self.crc.clone().finalize();
        self.inner.write_all(&crc.to_le_bytes())?;
        self.inner.flush()?;
        Ok((self.inner, total))
    }
}

/// A whole `kind` frame in memory, its sections written by `write`.
///
/// Panics only when a section's value cannot be encoded by bincode (a type with a sequence of
/// unknown length: a bug of the caller, found by its first test), never on data.
pub fn to_vec(kind: &Kind, write: impl FnOnce(&mut FrameWriter<Vec<u8>>) -> io::Result<()>) -> Vec<u8> {
    const IN_MEMORY: &str = "writing a frame to memory fails only on a value bincode cannot encode";
    let mut w = FrameWriter::new(Vec::new(), kind).expect(IN_MEMORY);
    write(&mut w).expect(IN_MEMORY);
    w.finish().expect(IN_MEMORY).0
}

/// Reads a checked frame's sections front to back (see the module docs for the checks).
pub struct FrameReader<R: Read + Seek> {
    inner: R,
    file: String,
    /// Offset of the next section.
    at: u64,
    /// Offset of the trailer.
    end: u64,
    /// Sections handed out so far.
    index: usize,
    block: Vec<u8>,
}

impl<'a> FrameReader<io::Cursor<&'a [u8]>> {
    /// [`FrameReader::open`] on bytes in memory.
    pub fn open_slice(bytes: &'a [u8], kind: &Kind, file: impl Into<String>) -> Result<Self, FrameError> {
        Self::open(io::Cursor::new(bytes), kind, file)
    }
}

impl FrameReader<io::BufReader<std::fs::File>> {
    /// [`FrameReader::open`] on the file at `path`, read in blocks; `file` names it in errors.
    pub fn open_file(path: &Path, kind: &Kind, file: impl Into<String>) -> Result<Self, FrameError> {
        let file = file.into();
        let f = std::fs::File::open(path).map_err(|source| FrameError::Io { file: file.clone(), source })?;
        Self::open(io::BufReader::with_capacity(1 << 20, f), kind, file)
    }
}

impl<R: Read + Seek> FrameReader<R> {
    /// Checks the magic, the format version, the trailer and the checksum of the `kind` frame
    /// in `inner` (from its start to its end), then stands before its first section.
    pub fn open(mut inner: R, kind: &Kind, file: impl Into<String>) -> Result<Self, FrameError> {
        let file = file.into();
        let io_err = |file: &String| {
            let file = file.clone();
            move |source| FrameError::Io { file, source }
        };
        let size = inner.seek(SeekFrom::End(0)).map_err(io_err(&file))?;
        inner.seek(SeekFrom::Start(0)).map_err(io_err(&file))?;
        let mut header = [0u8; HEADER_LEN as usize];
        let got = read_up_to(&mut inner, &mut header).map_err(io_err(&file))?;
        if got < 8 || header[..8] != kind.magic {
            let found = if got < 8 { format!("a {size}-byte file") } else { show_magic(&header[..8]) };
            return Err(FrameError::Magic { file, kind: kind.name, expected: show_magic(&kind.magic), found });
        }
        let damaged = |file: String, what: &str, expected: String, found: String| FrameError::Damaged {
            file,
            what: what.into(),
            expected,
            found,
        };
        if got < HEADER_LEN as usize {
            return Err(damaged(file, "truncated", "a 12-byte header".into(), format!("{size} bytes")));
        }
        let version = u32::from_le_bytes(header[8..12].try_into().expect("4 bytes"));
        if version != kind.version {
            return Err(FrameError::Version { file, found: version, expected: kind.version, hint: kind.old_version_hint });
        }
        if size < HEADER_LEN + TRAILER_LEN {
            return Err(damaged(
                file,
                "truncated",
                format!("at least {} bytes (header and trailer)", HEADER_LEN + TRAILER_LEN),
                format!("{size} bytes"),
            ));
        }
        let mut trailer = [0u8; TRAILER_LEN as usize];
        inner.seek(SeekFrom::Start(size - TRAILER_LEN)).map_err(io_err(&file))?;
        inner.read_exact(&mut trailer).map_err(io_err(&file))?;
        if trailer[..8] != END_MARKER {
            return Err(damaged(
                file,
                "truncated or extended",
                format!("the end marker {} 20 bytes before the end", show_magic(&END_MARKER)),
                format!("{} there ({size} bytes in all)", show_magic(&trailer[..8])),
            ));
        }
        let length = u64::from_le_bytes(trailer[8..16].try_into().expect("8 bytes"));
        if length != size {
            return Err(damaged(file, "length", format!("{length} bytes (the trailer's)"), format!("{size} bytes")));
        }
        let stored = u32::from_le_bytes(trailer[16..20].try_into().expect("4 bytes"));
        inner.seek(SeekFrom::Start(0)).map_err(io_err(&file))?;
        let mut crc = crc32fast::Hasher::new();
        let mut block = vec![0u8; BLOCK];
        let mut left = size - 4;
        while left > 0 {
            let n = left.min(BLOCK as u64) as usize;
            inner.read_exact(&mut block[..n]).map_err(io_err(&file))?;
            crc.update(&block[..n]);
            left -= n as u64;
        }
        let computed = crc.finalize();
        if computed != stored {
            return Err(FrameError::Checksum { file, stored, computed, covered: size - 4 });
        }
        inner.seek(SeekFrom::Start(HEADER_LEN)).map_err(io_err(&file))?;
        Ok(Self { inner, file, at: HEADER_LEN, end: size - TRAILER_LEN, index: 0, block })
    }

    /// The frame's name in errors.
    pub fn file(&self) -> &str {
        &self.file
    }

    fn layout(&self, what: &str, expected: impl Into<String>, found: impl Into<String>) -> FrameError {
        FrameError::Layout {
            file: self.file.clone(),
            index: self.index,
            what: what.into(),
            expected: expected.into(),
            found: found.into(),
        }
    }

    fn io(&self, source: io::Error) -> FrameError {
        FrameError::Io { file: self.file.clone(), source }
    }

    /// The next section's header, checked for `tag`; returns its payload length.
    fn section(&mut self, tag: Tag, what: &str) -> Result<u64, FrameError> {
        let left = self.end - self.at;
        if left < SECTION_HEADER_LEN {
            return Err(self.layout(what, Tag::name(tag as u8), "the end of the frame (it has fewer sections than this build reads)"));
        }
        let mut h = [0u8; SECTION_HEADER_LEN as usize];
        self.inner.read_exact(&mut h).map_err(|e| self.io(e))?;
        if h[0] != tag as u8 {
            return Err(self.layout(what, Tag::name(tag as u8), Tag::name(h[0])));
        }
        let len = u64::from_le_bytes(h[1..].try_into().expect("8 bytes"));
        if len > left - SECTION_HEADER_LEN {
            return Err(FrameError::Damaged {
                file: self.file.clone(),
                what: format!("section {} ({what})", self.index),
                expected: format!("at most the {} bytes before the trailer", left - SECTION_HEADER_LEN),
                found: format!("a length of {len} bytes"),
            });
        }
        self.at += SECTION_HEADER_LEN + len;
        Ok(len)
    }

    fn payload(&mut self, len: u64) -> Result<Vec<u8>, FrameError> {
        let mut bytes = vec![0u8; len as usize];
        self.inner.read_exact(&mut bytes).map_err(|e| self.io(e))?;
        self.index += 1;
        Ok(bytes)
    }

    /// The next section, a structured one, decoded as a `T`; `what` names it in errors.
    pub fn structured<T: DeserializeOwned>(&mut self, what: &str) -> Result<T, FrameError> {
        let len = self.section(Tag::Structured, what)?;
        if len > MAX_STRUCTURED as u64 {
            return Err(self.layout(what, format!("at most {MAX_STRUCTURED} bytes"), format!("{len} bytes")));
        }
        let index = self.index;
        let bytes = self.payload(len)?;
        let layout = |expected: String, found: String| FrameError::Layout {
            file: self.file.clone(),
            index,
            what: what.into(),
            expected,
            found,
        };
        let (value, used) = bincode::serde::decode_from_slice::<T, _>(&bytes, bincode_config())
            .map_err(|e| layout(format!("a {} (bincode)", short_type_name::<T>()), e.to_string()))?;
        if used != bytes.len() {
            return Err(layout(
                format!("{} bytes of {}", bytes.len(), short_type_name::<T>()),
                format!("{} bytes left over", bytes.len() - used),
            ));
        }
        Ok(value)
    }

    /// The next section, an opaque bytes one.
    pub fn bytes(&mut self, what: &str) -> Result<Vec<u8>, FrameError> {
        let len = self.section(Tag::Bytes, what)?;
        self.payload(len)
    }

    fn read_values<E: Element>(&mut self, dst: &mut [E]) -> Result<(), FrameError> {
        let mut block = std::mem::take(&mut self.block);
        block.resize(BLOCK, 0);
        for values in dst.chunks_mut(BLOCK / E::SIZE) {
            let bytes = &mut block[..values.len() * E::SIZE];
            if let Err(e) = self.inner.read_exact(bytes) {
                self.block = block;
                return Err(self.io(e));
            }
            for (v, b) in values.iter_mut().zip(bytes.chunks_exact(E::SIZE)) {
                *v = E::get(b);
            }
        }
        self.block = block;
        self.index += 1;
        Ok(())
    }

    fn array_into<E: Element>(&mut self, what: &str, dst: &mut [E]) -> Result<(), FrameError> {
        let len = self.section(E::TAG, what)?;
        let want = (dst.len() * E::SIZE) as u64;
        if len != want {
            return Err(self.layout(
                what,
                format!("{} values ({want} bytes)", dst.len()),
                format!("{} values ({len} bytes)", len as f64 / E::SIZE as f64),
            ));
        }
        self.read_values(dst)
    }

    fn array<E: Element>(&mut self, what: &str) -> Result<Vec<E>, FrameError> {
        let len = self.section(E::TAG, what)?;
        if len % E::SIZE as u64 != 0 {
            return Err(self.layout(what, format!("a multiple of {} bytes", E::SIZE), format!("{len} bytes")));
        }
        let mut values = vec![E::default(); (len / E::SIZE as u64) as usize];
        self.read_values(&mut values)?;
        Ok(values)
    }

    /// The next section, an `f32` array of any length.
    pub fn f32s(&mut self, what: &str) -> Result<Vec<f32>, FrameError> {
        self.array(what)
    }

    /// The next section, an `f32` array of exactly `dst.len()` values, into `dst`.
    pub fn f32s_into(&mut self, what: &str, dst: &mut [f32]) -> Result<(), FrameError> {
        self.array_into(what, dst)
    }

    /// The next section, a `u32` array of exactly `dst.len()` values, into `dst`.
    pub fn u32s_into(&mut self, what: &str, dst: &mut [u32]) -> Result<(), FrameError> {
        self.array_into(what, dst)
    }

    /// The next section, a `u64` array of exactly `dst.len()` values, into `dst`.
    pub fn u64s_into(&mut self, what: &str, dst: &mut [u64]) -> Result<(), FrameError> {
        self.array_into(what, dst)
    }

    /// The next section, a `u8` array of exactly `dst.len()` values, into `dst`.
    pub fn u8s_into(&mut self, what: &str, dst: &mut [u8]) -> Result<(), FrameError> {
        self.array_into(what, dst)
    }

    /// Fails unless every section was read.
    pub fn finish(self) -> Result<(), FrameError> {
        if self.at == self.end {
            Ok(())
        } else {
            Err(self.layout(
                "the end",
                "no more sections",
                format!("{} more bytes of sections (this build reads {} sections)", self.end - self.at, self.index),
            ))
        }
    }
}

/// `T`'s name without module paths: `Option<CheckpointMeta>`.
fn short_type_name<T>() -> String {
    let mut out = String::new();
    let mut word = String::new();
    for c in std::any::type_name::<T>().chars().chain(std::iter::once(' ')) {
        if c.is_alphanumeric() || c == '_' || c == ':' {
            word.push(c);
        } else {
            out.push_str(word.rsplit("::").next().unwrap_or_default());
            word.clear();
            out.push(c);
        }
    }
    out.pop();
    out
}

/// Reads until `buf` is full or the input ends; returns the bytes read.
fn read_up_to<R: Read>(r: &mut R, buf: &mut [u8]) -> io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    const KIND: Kind = Kind { magic: *b"TESTFRM\0", version: 3, name: "a test frame", old_version_hint: ": start over" };

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Head {
        name: String,
        dims: [usize; 3],
        scale: Option<f32>,
        counts: Vec<(u64, i32)>,
    }

    fn head() -> Head {
        Head { name: "x".into(), dims: [1, 2, 3], scale: Some(0.5), counts: vec![(7, -1), (8, 2)] }
    }

    /// A frame with a section of every kind; the f32 array spans several 64 KiB blocks.
    fn sample() -> (Vec<u8>, Vec<f32>) {
        let floats: Vec<f32> = (0..40_000).map(|i| i as f32 * 0.25 - 3.0).collect();
        let bytes = to_vec(&KIND, |w| {
            w.structured(&head())?;
            w.bytes(b"nested")?;
            w.f32s(&[&floats[..10_000], &floats[10_000..]])?;
            w.u32s(&[&[1, 2], &[3]])?;
            w.u64s(&[&[u64::MAX]])?;
            w.u8s(&[&[9, 8, 7]])?;
            w.f32s(&[])
        });
        (bytes, floats)
    }

    fn read_all(bytes: &[u8]) -> Result<(Head, Vec<u8>, Vec<f32>, [u32; 3], [u64; 1], [u8; 3], Vec<f32>), FrameError> {
        let mut r = FrameReader::open_slice(bytes, &KIND, "test.frame")?;
        let h = r.structured("head")?;
        let nested = r.bytes("nested")?;
        let floats = r.f32s("floats")?;
        let mut a = [0u32; 3];
        r.u32s_into("u32s", &mut a)?;
        let mut b = [0u64; 1];
        r.u64s_into("u64s", &mut b)?;
        let mut c = [0u8; 3];
        r.u8s_into("u8s", &mut c)?;
        let empty = r.f32s("empty")?;
        r.finish()?;
        Ok((h, nested, floats, a, b, c, empty))
    }

    #[test]
    fn a_frame_reads_back_as_written() {
        let (bytes, floats) = sample();
        let (h, nested, back, a, b, c, empty) = read_all(&bytes).unwrap();
        assert_eq!(h, head());
        assert_eq!(nested, b"nested");
        assert_eq!(back, floats);
        assert_eq!((a, b, c), ([1, 2, 3], [u64::MAX], [9, 8, 7]));
        assert!(empty.is_empty());
        // The layout of the module docs: header, sections, trailer with the whole length.
        assert_eq!(&bytes[..8], b"TESTFRM\0");
        assert_eq!(bytes[8..12], 3u32.to_le_bytes());
        assert_eq!(bytes[12], 1);
        let n = bytes.len();
        assert_eq!(&bytes[n - 20..n - 12], b"ACREND\0\0");
        assert_eq!(bytes[n - 12..n - 4], (n as u64).to_le_bytes());
        assert_eq!(bytes[n - 4..], crc32fast::hash(&bytes[..n - 4]).to_le_bytes());
        // Through a file, streamed.
        let path = std::env::temp_dir().join(format!("acr-frame-test-{}", std::process::id()));
        let file = std::fs::File::create(&path).unwrap();
        let mut w = FrameWriter::new(io::BufWriter::new(file), &KIND).unwrap();
        w.f32s(&[&floats]).unwrap();
        let (_, len) = w.finish().unwrap();
        assert_eq!(len, std::fs::metadata(&path).unwrap().len());
        let mut r = FrameReader::open_file(&path, &KIND, path.display().to_string()).unwrap();
        let mut back = vec![0.0; floats.len()];
        r.f32s_into("floats", &mut back).unwrap();
        r.finish().unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(back, floats);
    }

    fn error(bytes: &[u8]) -> String {
        read_all(bytes).err().expect("refused").to_string()
    }

    #[test]
    fn a_foreign_file_is_refused_by_its_magic() {
        let (bytes, _) = sample();
        let mut other = bytes.clone();
        other[..8].copy_from_slice(b"ACRCKPT\0");
        let e = error(&other);
        assert!(e.starts_with("test.frame: not a test frame") && e.contains("\"TESTFRM\\x00\"") && e.contains("\"ACRCKPT\\x00\""), "{e}");
        assert!(error(b"[run]\nenv = 1").contains("not a test frame"));
        assert!(error(b"TEST").contains("found a 4-byte file"));
        assert!(error(&[]).contains("found a 0-byte file"));
    }

    #[test]
    fn another_version_is_refused_by_its_number_before_the_checksum() {
        let (bytes, _) = sample();
        let mut old = bytes.clone();
        old[8..12].copy_from_slice(&2u32.to_le_bytes());
        let e = error(&old);
        assert_eq!(e, "test.frame: format version 2 is no longer read; this build reads version 3: start over");
        let mut new = bytes.clone();
        new[8..12].copy_from_slice(&4u32.to_le_bytes());
        assert!(error(&new).contains("format version 4 is newer than this build, which reads version 3"));
    }

    #[test]
    fn a_truncated_or_extended_frame_is_refused_by_its_length() {
        let (bytes, _) = sample();
        for cut in [bytes.len() - 1, bytes.len() / 2, 30, 13] {
            let e = error(&bytes[..cut]);
            assert!(e.contains("damaged: truncated"), "{cut}: {e}");
        }
        assert!(error(&bytes[..11]).contains("damaged: truncated: expected a 12-byte header, found 11 bytes"));
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(error(&longer).contains("damaged: truncated or extended"));
        // A trailer that lies about the length.
        let mut lying = bytes[..bytes.len() - 20].to_vec();
        lying.extend_from_slice(&END_MARKER);
        lying.extend_from_slice(&1u64.to_le_bytes());
        lying.extend_from_slice(&crc32fast::hash(&lying).to_le_bytes());
        let e = error(&lying);
        assert!(e.contains("damaged: length: expected 1 bytes (the trailer's)"), "{e}");
    }

    #[test]
    fn a_flipped_byte_is_a_checksum_error() {
        let (bytes, _) = sample();
        // Every byte of a small frame, and a spread of the big one's: section headers, payloads
        // and the CRC itself. (The magic and version are refused as such, the end marker and
        // the length as a truncation.)
        let small = to_vec(&KIND, |w| w.structured(&head()));
        for (frame, step) in [(&small, 1), (&bytes, 997)] {
            let n = frame.len();
            for at in (12..n - 20).step_by(step).chain(n - 4..n) {
                let mut flipped = frame.clone();
                flipped[at] ^= 0x20;
                let e = FrameReader::open_slice(&flipped, &KIND, "f").err().expect("refused").to_string();
                assert!(e.starts_with("f: damaged: checksum mismatch"), "byte {at}: {e}");
            }
            for at in n - 20..n - 4 {
                let mut flipped = frame.clone();
                flipped[at] ^= 0x20;
                let e = FrameReader::open_slice(&flipped, &KIND, "f").err().expect("refused").to_string();
                assert!(e.starts_with("f: damaged: "), "byte {at}: {e}");
            }
        }
    }

    #[test]
    fn sections_read_in_the_wrong_order_or_size_are_layout_errors() {
        let (bytes, _) = sample();
        let mut r = FrameReader::open_slice(&bytes, &KIND, "test.frame").unwrap();
        let e = r.f32s("floats").unwrap_err().to_string();
        assert_eq!(e, "test.frame: section 0 (floats): expected an f32 array, found a structured (bincode) section");
        let mut r = FrameReader::open_slice(&bytes, &KIND, "test.frame").unwrap();
        let e = r.structured::<(u8, u8)>("head").unwrap_err().to_string();
        assert!(e.contains("section 0 (head)") && e.contains("left over"), "{e}");
        let mut r = FrameReader::open_slice(&bytes, &KIND, "test.frame").unwrap();
        r.structured::<Head>("head").unwrap();
        r.bytes("nested").unwrap();
        let mut short = vec![0.0; 5];
        let e = r.f32s_into("floats", &mut short).unwrap_err().to_string();
        assert!(e.contains("section 2 (floats): expected 5 values (20 bytes), found 40000 values"), "{e}");
        // Fewer sections read than written, and more asked for than written.
        let r = FrameReader::open_slice(&bytes, &KIND, "test.frame").unwrap();
        assert!(r.finish().unwrap_err().to_string().contains("more bytes of sections"));
        let small = to_vec(&KIND, |w| w.u8s(&[&[1]]));
        let mut r = FrameReader::open_slice(&small, &KIND, "test.frame").unwrap();
        r.u8s_into("one", &mut [0]).unwrap();
        assert!(r.bytes("two").unwrap_err().to_string().contains("fewer sections than this build reads"));
    }
}
