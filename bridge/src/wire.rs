//! What crosses hosts: frames with an explicit, fixed-width little-endian layout, validated on
//! receipt like every iceoryx2 message.
//!
//! A Zenoh message carries one or more frames back to back. Each frame is a 40-byte header
//! and a body of `body_len` bytes:
//!
//! | offset | field | type | value |
//! |---|---|---|---|
//! | 0 | magic | `[u8; 4]` | `ACRB` |
//! | 4 | wire_version | `u16` | [`WIRE_VERSION`] |
//! | 6 | kind | `u16` | [`Kind`] |
//! | 8 | run_tag | `u64` | the run id's FNV-1a 64 ([`protocol::RunId::tag`]) |
//! | 16 | sender | `u32` | the sending host's id ([`host_id`] of its name) |
//! | 20 | incarnation | `u32` | the sending bridge process's random non-zero id |
//! | 24 | seq | `u64` | per sender incarnation and direction, from 0, +1 per frame |
//! | 32 | body_len | `u32` | bytes after the header |
//! | 36 | reserved | `u32` | 0 |
//!
//! Bodies, all little-endian:
//! - `Chunk`: the 72-byte `ChunkHeader` (fields in `protocol/CONTRACT.md` order), then the
//!   payload's `f32`s.
//! - `Report`: the 56-byte `EpisodeReportMessage`.
//! - `Weights`: the 56-byte `WeightsHeader`, then the snapshot's `f32`s.
//! - `Control`: the 32-byte `ControlMessage`.
//! - `Describe`: the run description's JSON bytes.
//! - `Members`: `count u32`, then `count` × (`actor_id u32`, `state u32`): an actor host's
//!   changes (1 joined, 2 left, 3 died), or, from the learner's host, the whole set of live
//!   actor ids of the run (state 1 each), so that hosts do not hand out one id twice.
//! - `Ack`: `incarnation u32, reserved u32, seq u64`: the learner's host has handed on every
//!   frame up to `seq` of that incarnation of the receiving actor host (flow control).
//!
//! Delivery is in order and complete (go-back-N, [`SeqCheck`]): the learner's host hands on
//! a frame only if it is the next of its sender's sequence, drops one it has seen or one after
//! a gap, and acknowledges the last it handed on; an actor host sends again everything not
//! acknowledged when the link comes back or when no acknowledgement has come for a while.

use protocol::{ChunkHeader, ControlMessage, Dims, EpisodeReportMessage, WeightsHeader};

pub const MAGIC: [u8; 4] = *b"ACRB";
pub const WIRE_VERSION: u16 = 1;
pub const HEADER_LEN: usize = 40;
pub const CHUNK_HEADER_LEN: usize = 72;
pub const REPORT_LEN: usize = 56;
pub const WEIGHTS_HEADER_LEN: usize = 56;
pub const CONTROL_LEN: usize = 32;
pub const ACK_LEN: usize = 16;
/// The largest body accepted (a weights snapshot of up to 64 Mi floats).
pub const MAX_BODY_LEN: usize = 256 << 20;

/// What a frame carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u16)]
pub enum Kind {
    Chunk = 1,
    Report = 2,
    Weights = 3,
    Control = 4,
    Describe = 5,
    Members = 6,
    Ack = 7,
}

impl Kind {
    fn from_wire(v: u16) -> Option<Self> {
        Some(match v {
            1 => Kind::Chunk,
            2 => Kind::Report,
            3 => Kind::Weights,
            4 => Kind::Control,
            5 => Kind::Describe,
            6 => Kind::Members,
            7 => Kind::Ack,
            _ => return None,
        })
    }
}

/// A host's 32-bit id: the low half of the FNV-1a 64 of its name.
pub fn host_id(name: &str) -> u32 {
    protocol::ids::fnv1a64(name.as_bytes()) as u32
}

/// Why a received frame was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error("frame too short: {found} bytes left, a header needs {HEADER_LEN}")]
    Truncated { found: usize },
    #[error("bad magic: expected ACRB, found {0:02x?}")]
    Magic([u8; 4]),
    #[error("wire version: expected {WIRE_VERSION}, found {0}")]
    Version(u16),
    #[error("unknown frame kind {0}")]
    Kind(u16),
    #[error("run tag: expected {expected:#x}, found {found:#x} (a frame of another run)")]
    RunTag { expected: u64, found: u64 },
    #[error("reserved header field is {0:#x}, expected 0")]
    Reserved(u32),
    #[error("body_len {body_len} but {left} bytes follow the header")]
    BodyLen { body_len: usize, left: usize },
    #[error("{kind:?} body of {found} bytes: expected {expected}")]
    BodySize { kind: Kind, expected: String, found: usize },
    #[error("{0}")]
    Body(String),
}

/// A frame's fixed header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameHeader {
    pub kind: Kind,
    pub run_tag: u64,
    pub sender: u32,
    pub incarnation: u32,
    pub seq: u64,
    pub body_len: u32,
}

/// One received frame, borrowed from the Zenoh payload.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    pub header: FrameHeader,
    pub body: &'a [u8],
}

/// Appends frames to one buffer (one Zenoh message).
#[derive(Debug)]
pub struct Writer {
    run_tag: u64,
    sender: u32,
    incarnation: u32,
    next_seq: u64,
    buf: Vec<u8>,
    frames: usize,
}

impl Writer {
    pub fn new(run_tag: u64, sender: u32, incarnation: u32) -> Self {
        Self { run_tag, sender, incarnation, next_seq: 0, buf: Vec::new(), frames: 0 }
    }

    pub fn incarnation(&self) -> u32 {
        self.incarnation
    }

    /// The seq the next frame gets.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// The bytes of the frames written since the last [`Writer::take`].
    pub fn len(&self) -> usize {
        self.buf.len()
    }

    pub fn is_empty(&self) -> bool {
        self.buf.is_empty()
    }

    pub fn frames(&self) -> usize {
        self.frames
    }

    /// The frames written so far, leaving the writer empty (the sequence goes on).
    pub fn take(&mut self) -> Vec<u8> {
        self.frames = 0;
        std::mem::take(&mut self.buf)
    }

    fn begin(&mut self, kind: Kind, body_len: usize) {
        assert!(body_len <= MAX_BODY_LEN, "frame body of {body_len} bytes");
        let b = &mut self.buf;
        b.reserve(HEADER_LEN + body_len);
        b.extend_from_slice(&MAGIC);
        b.extend_from_slice(&WIRE_VERSION.to_le_bytes());
        b.extend_from_slice(&(kind as u16).to_le_bytes());
        b.extend_from_slice(&self.run_tag.to_le_bytes());
        b.extend_from_slice(&self.sender.to_le_bytes());
        b.extend_from_slice(&self.incarnation.to_le_bytes());
        b.extend_from_slice(&self.next_seq.to_le_bytes());
        b.extend_from_slice(&(body_len as u32).to_le_bytes());
        b.extend_from_slice(&0u32.to_le_bytes());
        self.next_seq += 1;
        self.frames += 1;
    }

    pub fn chunk(&mut self, header: &ChunkHeader, payload: &[f32]) {
        self.begin(Kind::Chunk, CHUNK_HEADER_LEN + 4 * payload.len());
        put_chunk_header(&mut self.buf, header);
        put_f32s(&mut self.buf, payload);
    }

    pub fn report(&mut self, report: &EpisodeReportMessage) {
        self.begin(Kind::Report, REPORT_LEN);
        let b = &mut self.buf;
        put_u32(b, report.protocol_version);
        put_u32(b, report.actor_id);
        put_u64(b, report.run_tag);
        put_u64(b, report.episode_id);
        put_u64(b, report.policy_version);
        b.extend_from_slice(&report.episode_return.to_le_bytes());
        put_u64(b, report.length);
        put_u32(b, report.env_idx);
        put_u32(b, report.evaluation);
    }

    pub fn weights(&mut self, header: &WeightsHeader, values: &[f32]) {
        self.begin(Kind::Weights, WEIGHTS_HEADER_LEN + 4 * values.len());
        let b = &mut self.buf;
        put_u32(b, header.protocol_version);
        put_u32(b, header.latent_dim);
        put_u64(b, header.run_tag);
        put_u64(b, header.weights_version);
        put_u64(b, header.representation_version);
        put_u64(b, header.layout_id);
        put_u64(b, header.payload_len);
        b.extend_from_slice(&header.b.to_le_bytes());
        put_u32(b, header.reserved);
        put_f32s(b, values);
    }

    pub fn control(&mut self, control: &ControlMessage) {
        self.begin(Kind::Control, CONTROL_LEN);
        let b = &mut self.buf;
        put_u32(b, control.protocol_version);
        put_u32(b, control.phase);
        put_u64(b, control.run_tag);
        put_u64(b, control.seq);
        put_u32(b, control.paused);
        put_u32(b, control.shutdown);
    }

    pub fn describe(&mut self, json: &[u8]) {
        self.begin(Kind::Describe, json.len());
        self.buf.extend_from_slice(json);
    }

    pub fn ack(&mut self, incarnation: u32, seq: u64) {
        self.begin(Kind::Ack, ACK_LEN);
        put_u32(&mut self.buf, incarnation);
        put_u32(&mut self.buf, 0);
        put_u64(&mut self.buf, seq);
    }

    pub fn members(&mut self, entries: &[(u32, MemberState)]) {
        self.begin(Kind::Members, 4 + 8 * entries.len());
        put_u32(&mut self.buf, entries.len() as u32);
        for (id, state) in entries {
            put_u32(&mut self.buf, *id);
            put_u32(&mut self.buf, *state as u32);
        }
    }
}

/// An actor's state in a `Members` frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum MemberState {
    Joined = 1,
    Left = 2,
    Died = 3,
}

fn put_u32(b: &mut Vec<u8>, v: u32) {
    b.extend_from_slice(&v.to_le_bytes());
}

fn put_u64(b: &mut Vec<u8>, v: u64) {
    b.extend_from_slice(&v.to_le_bytes());
}

fn put_f32s(b: &mut Vec<u8>, values: &[f32]) {
    if cfg!(target_endian = "little") {
        // SAFETY: f32 has no padding and every bit pattern is a valid u8; on a little-endian
        // target its in-memory bytes are its little-endian encoding.
        let bytes = unsafe { std::slice::from_raw_parts(values.as_ptr().cast::<u8>(), 4 * values.len()) };
        b.extend_from_slice(bytes);
    } else {
        for v in values {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
}

fn put_chunk_header(b: &mut Vec<u8>, h: &ChunkHeader) {
    put_u32(b, h.protocol_version);
    put_u32(b, h.flags);
    put_u64(b, h.run_tag);
    put_u64(b, h.seq);
    put_u64(b, h.episode_id);
    put_u64(b, h.policy_version);
    put_u32(b, h.actor_id);
    put_u32(b, h.env_idx);
    put_u32(b, h.chunk_idx);
    put_u32(b, h.k_executed);
    put_u32(b, h.dims.obs_dim);
    put_u32(b, h.dims.act_dim);
    put_u32(b, h.dims.latent_dim);
    put_u32(b, h.dims.k);
}

/// A little-endian cursor over a body whose length was checked.
struct Cursor<'a>(&'a [u8]);

impl Cursor<'_> {
    fn u32(&mut self) -> u32 {
        let (head, rest) = self.0.split_at(4);
        self.0 = rest;
        u32::from_le_bytes(head.try_into().unwrap())
    }
    fn u64(&mut self) -> u64 {
        let (head, rest) = self.0.split_at(8);
        self.0 = rest;
        u64::from_le_bytes(head.try_into().unwrap())
    }
    fn f32(&mut self) -> f32 {
        f32::from_bits(self.u32())
    }
    fn f64(&mut self) -> f64 {
        f64::from_bits(self.u64())
    }
}

/// Reads the frames of one Zenoh message in order. Stops at the first malformed frame: after
/// it the boundaries of the rest cannot be trusted.
pub struct Reader<'a> {
    run_tag: u64,
    rest: &'a [u8],
    failed: bool,
}

impl<'a> Reader<'a> {
    pub fn new(run_tag: u64, bytes: &'a [u8]) -> Self {
        Self { run_tag, rest: bytes, failed: false }
    }
}

impl<'a> Iterator for Reader<'a> {
    type Item = Result<Frame<'a>, WireError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.rest.is_empty() || self.failed {
            return None;
        }
        let result = parse_frame(self.run_tag, self.rest);
        match &result {
            Ok((_, rest)) => self.rest = rest,
            Err(_) => self.failed = true,
        }
        Some(result.map(|(frame, _)| frame))
    }
}

fn parse_frame(run_tag: u64, bytes: &[u8]) -> Result<(Frame<'_>, &[u8]), WireError> {
    if bytes.len() < HEADER_LEN {
        return Err(WireError::Truncated { found: bytes.len() });
    }
    let (head, rest) = bytes.split_at(HEADER_LEN);
    let magic: [u8; 4] = head[0..4].try_into().unwrap();
    if magic != MAGIC {
        return Err(WireError::Magic(magic));
    }
    let mut c = Cursor(&head[4..]);
    let version = c.u32();
    let (version, kind) = (version as u16, (version >> 16) as u16);
    if version != WIRE_VERSION {
        return Err(WireError::Version(version));
    }
    let kind = Kind::from_wire(kind).ok_or(WireError::Kind(kind))?;
    let found_tag = c.u64();
    if found_tag != run_tag {
        return Err(WireError::RunTag { expected: run_tag, found: found_tag });
    }
    let sender = c.u32();
    let incarnation = c.u32();
    let seq = c.u64();
    let body_len = c.u32();
    let reserved = c.u32();
    if reserved != 0 {
        return Err(WireError::Reserved(reserved));
    }
    let len = body_len as usize;
    if len > rest.len() || len > MAX_BODY_LEN {
        return Err(WireError::BodyLen { body_len: len, left: rest.len() });
    }
    let (body, rest) = rest.split_at(len);
    let fixed = |expected: usize| {
        if len == expected {
            Ok(())
        } else {
            Err(WireError::BodySize { kind, expected: expected.to_string(), found: len })
        }
    };
    let with_floats = |min: usize| {
        if len >= min && (len - min).is_multiple_of(4) {
            Ok(())
        } else {
            Err(WireError::BodySize { kind, expected: format!("{min} + 4·n"), found: len })
        }
    };
    match kind {
        Kind::Chunk => with_floats(CHUNK_HEADER_LEN)?,
        Kind::Weights => with_floats(WEIGHTS_HEADER_LEN)?,
        Kind::Report => fixed(REPORT_LEN)?,
        Kind::Control => fixed(CONTROL_LEN)?,
        Kind::Ack => fixed(ACK_LEN)?,
        Kind::Describe => {}
        Kind::Members => {
            if len < 4 || len != 4 + 8 * u32::from_le_bytes(body[..4].try_into().unwrap()) as usize {
                return Err(WireError::BodySize { kind, expected: "4 + 8·count".into(), found: len });
            }
        }
    }
    let header = FrameHeader { kind, run_tag, sender, incarnation, seq, body_len };
    Ok((Frame { header, body }, rest))
}

/// Decoded bodies. Each checks only the layout; the values are checked by the receiving
/// endpoint (`protocol`'s validation), as for a message from a local actor.
impl<'a> Frame<'a> {
    pub fn chunk(&self, floats: &mut Vec<f32>) -> ChunkHeader {
        let mut c = Cursor(&self.body[..CHUNK_HEADER_LEN]);
        let header = ChunkHeader {
            protocol_version: c.u32(),
            flags: c.u32(),
            run_tag: c.u64(),
            seq: c.u64(),
            episode_id: c.u64(),
            policy_version: c.u64(),
            actor_id: c.u32(),
            env_idx: c.u32(),
            chunk_idx: c.u32(),
            k_executed: c.u32(),
            dims: Dims { obs_dim: c.u32(), act_dim: c.u32(), latent_dim: c.u32(), k: c.u32() },
        };
        get_f32s(&self.body[CHUNK_HEADER_LEN..], floats);
        header
    }

    pub fn report(&self) -> EpisodeReportMessage {
        let mut c = Cursor(self.body);
        EpisodeReportMessage {
            protocol_version: c.u32(),
            actor_id: c.u32(),
            run_tag: c.u64(),
            episode_id: c.u64(),
            policy_version: c.u64(),
            episode_return: c.f64(),
            length: c.u64(),
            env_idx: c.u32(),
            evaluation: c.u32(),
        }
    }

    pub fn weights(&self, floats: &mut Vec<f32>) -> WeightsHeader {
        let mut c = Cursor(&self.body[..WEIGHTS_HEADER_LEN]);
        let header = WeightsHeader {
            protocol_version: c.u32(),
            latent_dim: c.u32(),
            run_tag: c.u64(),
            weights_version: c.u64(),
            representation_version: c.u64(),
            layout_id: c.u64(),
            payload_len: c.u64(),
            b: c.f32(),
            reserved: c.u32(),
        };
        get_f32s(&self.body[WEIGHTS_HEADER_LEN..], floats);
        header
    }

    pub fn control(&self) -> ControlMessage {
        let mut c = Cursor(self.body);
        ControlMessage {
            protocol_version: c.u32(),
            phase: c.u32(),
            run_tag: c.u64(),
            seq: c.u64(),
            paused: c.u32(),
            shutdown: c.u32(),
        }
    }

    /// An `Ack`'s (incarnation, seq).
    pub fn ack(&self) -> (u32, u64) {
        let mut c = Cursor(self.body);
        let incarnation = c.u32();
        c.u32();
        (incarnation, c.u64())
    }

    pub fn members(&self) -> Result<Vec<(u32, MemberState)>, WireError> {
        let mut c = Cursor(&self.body[4..]);
        (0..(self.body.len() - 4) / 8)
            .map(|_| {
                let id = c.u32();
                let state = match c.u32() {
                    1 => MemberState::Joined,
                    2 => MemberState::Left,
                    3 => MemberState::Died,
                    s => return Err(WireError::Body(format!("member state {s} of actor {id}: expected 1, 2 or 3"))),
                };
                Ok((id, state))
            })
            .collect()
    }
}

fn get_f32s(bytes: &[u8], out: &mut Vec<f32>) {
    out.clear();
    out.extend(bytes.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())));
}

/// What [`SeqCheck::see`] says of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Seen {
    /// The next in its sender's sequence (or the first seen of a sender): hand it on.
    Next,
    /// Already handed on (sent again): drop it.
    Duplicate,
    /// After a gap: drop it and wait; the sender sends again everything not acknowledged
    /// (go-back-N), so frames are handed on in order and none is skipped.
    Early,
}

/// Follows each sender incarnation's sequence for in-order delivery.
#[derive(Debug, Default)]
pub struct SeqCheck {
    next: std::collections::BTreeMap<(u32, u32), u64>,
    pub duplicates: u64,
    pub early: u64,
}

impl SeqCheck {
    pub fn see(&mut self, sender: u32, incarnation: u32, seq: u64) -> Seen {
        let next = self.next.entry((sender, incarnation)).or_insert(seq);
        if seq < *next {
            self.duplicates += 1;
            return Seen::Duplicate;
        }
        if seq > *next {
            self.early += 1;
            return Seen::Early;
        }
        *next = seq + 1;
        Seen::Next
    }

    /// Forgets every incarnation of `sender` but `keep`.
    pub fn keep_only(&mut self, sender: u32, keep: u32) {
        self.next.retain(|&(s, i), _| s != sender || i == keep);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunk_header() -> ChunkHeader {
        ChunkHeader {
            protocol_version: 1,
            flags: 4,
            run_tag: 0xabc,
            seq: 7,
            episode_id: 3,
            policy_version: 2,
            actor_id: 5,
            env_idx: 1,
            chunk_idx: 9,
            k_executed: 4,
            dims: Dims { obs_dim: 2, act_dim: 1, latent_dim: 1, k: 4 },
        }
    }

    #[test]
    fn frames_round_trip_in_order() {
        let mut w = Writer::new(0xabc, 42, 9);
        let payload: Vec<f32> = (0..19).map(|i| i as f32 * 0.5 - 3.0).collect();
        w.chunk(&chunk_header(), &payload);
        let report = EpisodeReportMessage {
            protocol_version: 1,
            actor_id: 5,
            run_tag: 0xabc,
            episode_id: 3,
            policy_version: 2,
            episode_return: -12.25,
            length: 50,
            env_idx: 1,
            evaluation: 0,
        };
        w.report(&report);
        let control = ControlMessage { protocol_version: 1, phase: 1, run_tag: 0xabc, seq: 4, paused: 0, shutdown: 1 };
        w.control(&control);
        let wh = WeightsHeader {
            protocol_version: 1,
            latent_dim: 1,
            run_tag: 0xabc,
            weights_version: 8,
            representation_version: 2,
            layout_id: 77,
            payload_len: 3,
            b: 1.5,
            reserved: 0,
        };
        w.weights(&wh, &[1.0, -2.0, f32::MIN_POSITIVE]);
        w.members(&[(3, MemberState::Died), (4, MemberState::Joined)]);
        w.describe(b"{}");
        w.ack(9, 1234);
        assert_eq!(w.frames(), 7);
        let bytes = w.take();
        let frames: Vec<Frame> = Reader::new(0xabc, &bytes).map(|f| f.unwrap()).collect();
        assert_eq!(frames.len(), 7);
        assert_eq!(frames.iter().map(|f| f.header.seq).collect::<Vec<_>>(), [0, 1, 2, 3, 4, 5, 6]);
        assert!(frames.iter().all(|f| f.header.sender == 42 && f.header.incarnation == 9));
        let mut floats = Vec::new();
        assert_eq!(frames[0].chunk(&mut floats), chunk_header());
        assert_eq!(floats, payload);
        assert_eq!(frames[1].report(), report);
        assert_eq!(frames[2].control(), control);
        assert_eq!(frames[3].weights(&mut floats), wh);
        assert_eq!(floats, [1.0, -2.0, f32::MIN_POSITIVE]);
        assert_eq!(frames[4].members().unwrap(), [(3, MemberState::Died), (4, MemberState::Joined)]);
        assert_eq!(frames[5].body, b"{}");
        assert_eq!(frames[6].ack(), (9, 1234));
        // The sequence goes on after a take.
        w.control(&control);
        let more = w.take();
        assert_eq!(Reader::new(0xabc, &more).next().unwrap().unwrap().header.seq, 7);
    }

    #[test]
    fn the_layout_is_the_documented_one() {
        let mut w = Writer::new(0x0102_0304_0506_0708, 0x0a0b_0c0d, 3);
        w.control(&ControlMessage::default());
        let b = w.take();
        assert_eq!(b.len(), HEADER_LEN + CONTROL_LEN);
        assert_eq!(&b[0..4], b"ACRB");
        assert_eq!(&b[4..6], &[1, 0]);
        assert_eq!(&b[6..8], &[4, 0]);
        assert_eq!(&b[8..16], &[8, 7, 6, 5, 4, 3, 2, 1]);
        assert_eq!(&b[16..20], &[0x0d, 0x0c, 0x0b, 0x0a]);
        assert_eq!(&b[20..24], &[3, 0, 0, 0]);
        assert_eq!(&b[32..36], &[CONTROL_LEN as u8, 0, 0, 0]);
    }

    #[test]
    fn malformed_frames_are_refused_by_name() {
        let mut w = Writer::new(1, 2, 3);
        w.chunk(&chunk_header(), &[0.0; 3]);
        let good = w.take();
        let first = |bytes: &[u8], tag: u64| Reader::new(tag, bytes).next().unwrap().unwrap_err();
        assert_eq!(first(&good, 9), WireError::RunTag { expected: 9, found: 1 });
        assert!(matches!(first(&good[..30], 1), WireError::Truncated { found: 30 }));
        assert!(matches!(first(&good[..good.len() - 1], 1), WireError::BodyLen { .. }));
        let mut bad = good.clone();
        bad[0] = b'X';
        assert!(matches!(first(&bad, 1), WireError::Magic(_)));
        let mut bad = good.clone();
        bad[4] = 9;
        assert_eq!(first(&bad, 1), WireError::Version(9));
        let mut bad = good.clone();
        bad[6] = 99;
        assert_eq!(first(&bad, 1), WireError::Kind(99));
        let mut bad = good.clone();
        bad[36] = 1;
        assert_eq!(first(&bad, 1), WireError::Reserved(1));
        // A chunk body that is not a header plus whole floats.
        let mut bad = good.clone();
        bad[32] -= 1;
        bad.pop();
        assert!(matches!(first(&bad, 1), WireError::BodySize { kind: Kind::Chunk, .. }));
        // A reader stops at the first bad frame.
        let mut two = good.clone();
        two.extend_from_slice(&bad);
        two.extend_from_slice(&good);
        let results: Vec<_> = Reader::new(1, &two).collect();
        assert_eq!(results.len(), 2);
        assert!(results[0].is_ok() && results[1].is_err());
    }

    #[test]
    fn members_with_a_bad_state_are_refused() {
        let mut w = Writer::new(1, 2, 3);
        w.members(&[(3, MemberState::Left)]);
        let mut b = w.take();
        b[HEADER_LEN + 8] = 7;
        let frame = Reader::new(1, &b).next().unwrap().unwrap();
        assert!(frame.members().unwrap_err().to_string().contains("member state 7"));
    }

    #[test]
    fn frames_go_on_in_order_only() {
        let mut s = SeqCheck::default();
        assert_eq!(s.see(1, 7, 0), Seen::Next);
        assert_eq!(s.see(1, 7, 1), Seen::Next);
        // 2 and 3 were lost: 4 waits for them to come again.
        assert_eq!(s.see(1, 7, 4), Seen::Early);
        assert_eq!(s.see(1, 7, 1), Seen::Duplicate);
        assert_eq!(s.see(1, 7, 2), Seen::Next);
        assert_eq!(s.see(1, 7, 3), Seen::Next);
        assert_eq!(s.see(1, 7, 4), Seen::Next);
        // A restarted host (new incarnation) starts a sequence of its own; a sender first seen
        // mid-stream (this side restarted) is taken from there.
        assert_eq!(s.see(1, 8, 0), Seen::Next);
        assert_eq!(s.see(2, 7, 5), Seen::Next);
        s.keep_only(1, 8);
        assert_eq!(s.see(1, 7, 9), Seen::Next);
        assert_eq!((s.duplicates, s.early), (1, 1));
    }
}
