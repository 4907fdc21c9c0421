//! The checks of the fuzz targets (issue 19), one function per parser of outside bytes: each
//! must accept or refuse any input without panicking (or allocating absurdly), and what it
//! accepts must hold the stated property. The libFuzzer targets in `fuzz_targets/` call these,
//! and `tests/tests/fuzz_corpus.rs` runs every file of `corpus/` (and every crash once found)
//! through them in the ordinary tests, so the corpus is a regression suite.

#![allow(dead_code)]

use std::path::Path;

/// A chunk transition as a same-user sender could write it: any 72 header bytes and any payload.
/// `validate_chunk` must accept or reject it without panicking, and what it accepts must read
/// back through `ChunkRef` within the payload.
pub fn chunk(data: &[u8]) {
    use protocol::{ChunkHeader, ChunkRef, Dims, RunId, validate_chunk};

    let size = size_of::<ChunkHeader>();
    if data.len() < size {
        return;
    }
    // SAFETY: ChunkHeader is repr(C) of integers only: every bit pattern is a value.
    let header: ChunkHeader = unsafe { std::ptr::read_unaligned(data.as_ptr().cast()) };
    let payload: Vec<f32> =
        data[size..].chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    let dims = Dims::new(3, 2, 2, 2).unwrap();
    let tag = RunId::new("fuzz").unwrap().tag();
    if validate_chunk(&header, &payload, &dims, tag).is_ok() {
        let view = ChunkRef::new(&header, &payload);
        let k = view.k_executed() as usize;
        assert!(k >= 1 && k <= 2);
        let _ = (view.states(), view.latent(), view.actions(), view.executed_rewards(), view.last_state());
    }
}

/// A weights snapshot as a same-user sender could write it: any 56 header bytes and any payload.
/// `validate_weights` accepts or rejects it without panicking; an accepted one runs through the
/// actors' forward (`protocol::snapshot`) without panicking either.
pub fn weights(data: &[u8]) {
    use protocol::snapshot::{Activation, DecoderLayout, ForwardScratch, PolicyLayout, Snapshot, SnapshotLayout};
    use protocol::{LayoutId, RunId, WeightsHeader, WeightsSpec, WeightsVersion, validate_weights};

    let size = size_of::<WeightsHeader>();
    if data.len() < size + 1 {
        return;
    }
    // SAFETY: WeightsHeader is repr(C) of integers and one f32: every bit pattern is a value.
    let header: WeightsHeader = unsafe { std::ptr::read_unaligned(data[1..].as_ptr().cast()) };
    let held = (data[0] & 1 == 1).then_some(WeightsVersion(u64::from(data[0] >> 1)));
    let values: Vec<f32> =
        data[size + 1..].chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    let layout = SnapshotLayout {
        obs_dim: 2,
        act_dim: 1,
        k: 2,
        latent_dim: 1,
        policy: PolicyLayout::deterministic(&[2]),
        decoder: DecoderLayout::mlp(&[2], Activation::Relu),
    };
    let spec = WeightsSpec { layout_id: LayoutId(layout.layout_id()), len: layout.len() };
    let tag = RunId::new("fuzz").unwrap().tag();
    if validate_weights(&header, &values, &spec, 1, tag, held).is_ok() {
        // The header's checks passed; the body's tail (b, the action bounds) is the snapshot's.
        let Ok(snap) = Snapshot::with_id(&layout, header.layout_id, &values) else { return };
        let mut scratch = ForwardScratch::new(&layout, 1);
        let mut z = [0.0f32; 1];
        snap.policy(&[0.5, -0.5], 1, &mut scratch, &mut z).unwrap();
        snap.latent_from_z(&mut z);
        let mut chunk = [0.0f32; 2];
        snap.decode(&[0.5, -0.5], &z, 1, &mut scratch, &mut chunk).unwrap();
    }
}

/// Control messages, episode reports and run descriptions as a same-user sender could write
/// them: accepted or rejected, never a panic.
pub fn messages(data: &[u8]) {
    use protocol::describe::RunDescription;
    use protocol::{ControlMessage, EpisodeReportMessage, RunId};

    let tag = RunId::new("fuzz").unwrap().tag();
    if data.len() >= size_of::<ControlMessage>() {
        // SAFETY: repr(C) of integers only.
        let c: ControlMessage = unsafe { std::ptr::read_unaligned(data.as_ptr().cast()) };
        let _ = c.to_control(tag);
    }
    if data.len() >= size_of::<EpisodeReportMessage>() {
        // SAFETY: repr(C) of integers and one f64: every bit pattern is a value.
        let r: EpisodeReportMessage = unsafe { std::ptr::read_unaligned(data.as_ptr().cast()) };
        if let Ok(report) = r.to_report(tag) {
            assert!(report.episode_return.is_finite() && report.length >= 1);
        }
    }
    if let Ok(d) = RunDescription::from_bytes(data) {
        // An accepted description has a valid layout that matches its id.
        assert_eq!(d.layout().layout_id(), d.layout_id);
    }
}

/// An exported policy file (`learner export`, safetensors) from anywhere: `PolicyFile::from_bytes`
/// accepts or refuses it with an error, never a panic or an absurd allocation.
pub fn policy_file(data: &[u8]) {
    use protocol::policy_file::PolicyFile;

    if let Ok(file) = PolicyFile::from_bytes(data, "fuzz input") {
        assert_eq!(file.values.len(), file.layout.len());
    }
}

/// A checkpoint file's bytes, damaged in any way: `Checkpoint::from_bytes` reads it whole or
/// refuses it, never a panic or an absurd allocation; the algorithm (TD3) state inside an
/// accepted one is parsed as resume would.
pub fn checkpoint(data: &[u8]) {
    use learner::service::checkpoint::Checkpoint;

    if let Ok(ck) = Checkpoint::from_bytes(data, Path::new("fuzz.acrck")) {
        if let Some(td3) = ck.algorithm.as_deref() {
            let _ = learner::td3::Td3State::from_bytes(td3);
        }
    }
    // The TD3 state's own format, directly.
    let _ = learner::td3::Td3State::from_bytes(data);
}

/// A replay buffer file's bytes, damaged in any way: `ChunkReplay::read_from` reads it whole or
/// refuses it, never a panic or an absurd allocation.
pub fn replay(data: &[u8]) {
    use learner::replay::ChunkReplay;

    let _ = ChunkReplay::read_from(std::io::Cursor::new(data));
}

/// A config file and its `--set` overrides from anywhere (the input's lines after a line `---`
/// are overrides): `LearnerConfig::from_toml` accepts or refuses with an error, never a panic;
/// an accepted config validates, writes back and reads back as itself.
pub fn config(data: &[u8]) {
    use learner::config::LearnerConfig;

    let Ok(text) = std::str::from_utf8(data) else { return };
    let (file, overrides) = match text.split_once("\n---\n") {
        Some((file, rest)) => (file, rest.lines().map(str::to_string).collect::<Vec<_>>()),
        None => (text, Vec::new()),
    };
    if let Ok(config) = LearnerConfig::from_toml(file, &overrides, Path::new("fuzz.toml")) {
        assert!(config.validate().is_ok());
        let again = LearnerConfig::from_toml(&config.to_toml(), &[], Path::new("fuzz.toml"))
            .expect("a config written by to_toml reads back");
        assert_eq!(again, config);
    }
}
