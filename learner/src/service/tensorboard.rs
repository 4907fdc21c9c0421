//! TensorBoard event files beside `metrics.jsonl` (issue 18): `runs/<name>/tb/`, one file
//! per learner process (a resumed run adds one; TensorBoard reads the folder as one run), with
//! each metrics line's numbers as scalars at `step` = env steps, under the line's own names
//! (`charts/episodic_return`, `charts/SPS`, `losses/qf_loss`, …: `metrics::scalars`, the
//! vocabulary of `docs/metrics.md`).
//! TensorBoard keeps one value per tag and step, so of two lines at the same env steps (a
//! stage change) it shows one.
//!
//! The format is TensorFlow's: records of `u64` length, its masked CRC-32C, the bytes of one
//! `Event` protobuf and their masked CRC-32C; the first event names the file version. The
//! messages are encoded by `prost` (the fields of `tensorflow/core/util/event.proto` and
//! `summary.proto` that scalars use) and the checksums by `crc32c`. A test reads the files
//! back with the real `tensorboard` package.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};


#[derive(Clone, PartialEq, prost::Message)]
struct Event {
    #[prost(double, tag = "1")]
    wall_time: f64,
    #[prost(int64, tag = "2")]
    step: i64,
    #[prost(oneof = "What", tags = "3, 5")]
    what: Option<What>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
enum What {
    #[prost(string, tag = "3")]
    FileVersion(String),
    #[prost(message, tag = "5")]
    Summary(Summary),
}

#[derive(Clone, PartialEq, prost::Message)]
struct Summary {
    #[prost(message, repeated, tag = "1")]
    value: Vec<SummaryValue>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct SummaryValue {
    #[prost(string, tag = "1")]
    tag: String,
    #[prost(float, tag = "2")]
    simple_value: f32,
}

/// TensorFlow's record checksum: CRC-32C, rotated right by 15 bits, plus a constant.
fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// One event file, appended to and flushed event by event.
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl EventWriter {
    /// Creates `dir` if needed and a new event file in it, named as TensorFlow names them
    /// (`events.out.tfevents.<seconds>.<host>.<pid>.<n>`), starting with the version event.
    pub fn create(dir: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_else(|_| "localhost".into());
        let mut n = 0;
        let path = loop {
            let p = dir.join(format!("events.out.tfevents.{}.{}.{}.{n}", now.as_secs(), host.trim(), std::process::id()));
            if !p.exists() {
                break p;
            }
            n += 1;
        };
        let file = std::fs::OpenOptions::new().create_new(true).write(true).open(&path)?;
        let mut w = Self { path, out: BufWriter::new(file) };
        w.event(&Event { wall_time: now.as_secs_f64(), step: 0, what: Some(What::FileVersion("brain.Event:2".into())) })?;
        Ok(w)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// One event of scalars `(tag, value)` at `step`, flushed.
    pub fn scalars<S: AsRef<str>>(&mut self, step: i64, wall_time: f64, values: &[(S, f32)]) -> std::io::Result<()> {
        let summary = Summary {
            value: values.iter().map(|(tag, v)| SummaryValue { tag: tag.as_ref().to_string(), simple_value: *v }).collect(),
        };
        self.event(&Event { wall_time, step, what: Some(What::Summary(summary)) })
    }

    fn event(&mut self, event: &Event) -> std::io::Result<()> {
        let data = prost::Message::encode_to_vec(event);
        let len = (data.len() as u64).to_le_bytes();
        self.out.write_all(&len)?;
        self.out.write_all(&masked_crc(&len).to_le_bytes())?;
        self.out.write_all(&data)?;
        self.out.write_all(&masked_crc(&data).to_le_bytes())?;
        self.out.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The record framing as TensorFlow reads it: length, its checksum, data, its checksum.
    #[test]
    fn records_carry_tensorflows_checksums() {
        // The masked CRC-32C of an empty string and of "a", as TensorFlow's
        // `masked_crc32c` computes them (crc32c("") = 0, crc32c("a") = 0xc1d04330).
        assert_eq!(masked_crc(b""), 0xa282_ead8);
        assert_eq!(masked_crc(b"a"), 0xc1d0_4330u32.rotate_right(15).wrapping_add(0xa282_ead8));
        let dir = std::env::temp_dir().join(format!("acr-tb-unit-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut w = EventWriter::create(&dir).unwrap();
        w.scalars(5, 1.0, &[("charts/SPS", 2.5)]).unwrap();
        let bytes = std::fs::read(w.path()).unwrap();
        let mut at = 0;
        let mut events = Vec::new();
        while at < bytes.len() {
            let len_bytes = &bytes[at..at + 8];
            let len = u64::from_le_bytes(len_bytes.try_into().unwrap()) as usize;
            assert_eq!(u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap()), masked_crc(len_bytes));
            let data = &bytes[at + 12..at + 12 + len];
            assert_eq!(u32::from_le_bytes(bytes[at + 12 + len..at + 16 + len].try_into().unwrap()), masked_crc(data));
            events.push(<Event as prost::Message>::decode(data).unwrap());
            at += 16 + len;
        }
        assert_eq!(events.len(), 2);
        assert_eq!(events[0].what, Some(What::FileVersion("brain.Event:2".into())));
        let Some(What::Summary(s)) = &events[1].what else { panic!("a summary") };
        assert_eq!((events[1].step, s.value[0].tag.as_str(), s.value[0].simple_value), (5, "charts/SPS", 2.5));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
