//! `cargo bench -p bridge --bench bridge`: the bridge against direct iceoryx2, over loopback.
//!
//! The learner side runs in this process (a real `LearnerEndpoint`); the actor side is this
//! same binary started again as a child process (a real `ActorEndpoint`). `direct`: both in
//! one iceoryx2 namespace. `tcp`, `tls` and `quic`: the child in namespace
//! `ACR_IOX_NAMESPACE=…`, joined by the real `bridge learner-host` and `bridge actor-host` over
//! loopback, clear TCP, mutual TLS over TCP, or QUIC with the same mutual TLS (certificates
//! made by `bridge certs` for the run). For each:
//!
//! 1. **throughput**: the actor sends `N` chunk transitions (Pusher's shapes: obs 23, act 7,
//!    latent 7, k 4: 154 floats, 688 bytes with the header) as fast as it can; chunks/s from
//!    the first to the last received, and how many were lost (count and sequence gaps);
//! 2. **round trip**: a chunk up, a control message down, `M` times; p50 and p99;
//! 3. **weights**: a 321,934-float snapshot (policy and decoder 384-384) published, the time
//!    until the actor holds it (one clock: CLOCK_MONOTONIC of the same machine), `W` times.
//!
//! Over a bridge, also the link's drops (`link_drops`: times the actor host saw the learner's
//! host go, from its counters) and the messages it sent again (`messages_resent`).
//!
//! Prints one line per figure and a final JSON line with `tcp_chunks_per_s`,
//! `tls_chunks_per_s`, `tls_lost`, `tls_link_drops`, `quic_chunks_per_s`, `quic_lost`,
//! `quic_link_drops` (each link's `…_lost` and `…_link_drops`) and `tls_over_tcp_throughput`,
//! `quic_over_tcp_throughput` beside the full figures. Options (after `--`): `--chunks N`
//! (default 400000), `--rtt M` (2000), `--weights W` (20), `--only direct|tcp|tls|quic`
//! (`bridge`: tcp; a comma-separated list, e.g. `tcp,tls,quic`), `--logs DIR` (the bridges'
//! stderr there, filtered by `BRIDGE_BENCH_LOG`, default `warn`, e.g.
//! `zenoh_transport=debug,zenoh_link_tls=debug`).
//! Targets (issues 17, 36): ≥ 200k chunks/s through one bridge, none lost; over TLS no link
//! drop and ≥ 200k chunks/s or ≥ 70 % of TCP's rate, whichever is lower. QUIC has no target:
//! measured beside them.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use protocol::describe::{RunDescription, read_run_description};
use protocol::snapshot::{Activation, DecoderLayout, PolicyLayout, SnapshotLayout};
use protocol::*;

const DIMS: Dims = Dims { obs_dim: 23, act_dim: 7, latent_dim: 7, k: 4 };

/// What is measured, in this order: iceoryx2 alone, then the bridge over each link.
const MODES: [&str; 4] = ["direct", "tcp", "tls", "quic"];

fn layout() -> SnapshotLayout {
    SnapshotLayout {
        obs_dim: 23,
        act_dim: 7,
        k: 4,
        latent_dim: 7,
        policy: PolicyLayout::deterministic(&[384, 384]),
        decoder: DecoderLayout::mlp(&[384, 384], Activation::Relu),
    }
}

fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: a valid pointer to a timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn arg(args: &[String], name: &str, default: u64) -> u64 {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map(|v| v.parse().unwrap_or_else(|_| panic!("{name} takes a number")))
        .unwrap_or(default)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("--child") {
        return child(&args[2], arg(&args, "--chunks", 0), arg(&args, "--rtt", 0), arg(&args, "--weights", 0));
    }
    let chunks = arg(&args, "--chunks", 400_000);
    let rtt = arg(&args, "--rtt", 2000);
    let weights = arg(&args, "--weights", 20);
    let only: Option<Vec<String>> = args.iter().position(|a| a == "--only").and_then(|i| args.get(i + 1)).map(|o| {
        o.split(',').map(|m| if m == "bridge" { "tcp".to_string() } else { m.to_string() }).collect()
    });
    if let Some(modes) = &only {
        for m in modes {
            anyhow::ensure!(MODES.contains(&m.as_str()), "--only {m}: expected direct, tcp, tls or quic");
        }
    }
    let logs = args.iter().position(|a| a == "--logs").and_then(|i| args.get(i + 1)).map(std::path::PathBuf::from);
    let mut results = serde_json::Map::new();
    for mode in MODES {
        if only.as_ref().is_some_and(|o| !o.iter().any(|m| m == mode)) {
            continue;
        }
        let started = Instant::now();
        let r = measure(mode, chunks, rtt, weights, logs.as_deref())?;
        println!(
            "{mode:>6}: {:>9.0} chunks/s ({} of {chunks} received, {} lost, {} sequence gaps, {} link drops) | round trip p50 {:.0} µs p99 {:.0} µs | {}-float weights in {:.2} ms (median of {weights}, max {:.2} ms) | {:.0} s",
            r["chunks_per_s"].as_f64().unwrap(),
            r["received"],
            r["lost"],
            r["seq_gaps"],
            r["link_drops"],
            r["rtt_p50_us"].as_f64().unwrap(),
            r["rtt_p99_us"].as_f64().unwrap(),
            layout().len(),
            r["weights_p50_ms"].as_f64().unwrap(),
            r["weights_max_ms"].as_f64().unwrap(),
            started.elapsed().as_secs_f64(),
        );
        results.insert(mode.into(), r);
    }
    let rates: Vec<Option<f64>> = MODES.iter().map(|m| results.get(*m).and_then(|r| r["chunks_per_s"].as_f64())).collect();
    let rate = |m: &str| rates[MODES.iter().position(|x| *x == m).unwrap()];
    if let (Some(d), Some(b)) = (rate("direct"), rate("tcp")) {
        results.insert("bridge_over_direct_throughput".into(), (b / d).into());
    }
    for secure in ["tls", "quic"] {
        if let (Some(t), Some(s)) = (rate("tcp"), rate(secure)) {
            results.insert(format!("{secure}_over_tcp_throughput"), (s / t).into());
        }
    }
    for mode in ["tcp", "tls", "quic"] {
        if let Some(r) = results.get(mode).cloned() {
            results.insert(format!("{mode}_chunks_per_s"), r["chunks_per_s"].clone());
            results.insert(format!("{mode}_lost"), r["lost"].clone());
            results.insert(format!("{mode}_link_drops"), r["link_drops"].clone());
        }
    }
    results.insert("chunk_floats".into(), DIMS.chunk_payload_len().into());
    results.insert("weights_floats".into(), layout().len().into());
    println!("{}", serde_json::Value::Object(results));
    Ok(())
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

struct Killed(std::process::Child);
impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn measure(mode: &str, chunks: u64, rtt: u64, weights: u64, logs: Option<&std::path::Path>) -> anyhow::Result<serde_json::Value> {
    let bridged = mode != "direct";
    let run = RunId::unique("bench-bridge");
    let ns = format!("bb{}", std::process::id() % 100_000);
    let layout = layout();
    let mut description = RunDescription::new("pusher", &layout);
    description.connect_timeout_s = 30.0;
    let mut config = LearnerConfig::new(run.clone(), DIMS);
    config.max_weights_len = layout.len();
    config.description = Some(description.to_bytes());
    let mut learner = LearnerEndpoint::create(config)?;

    let mut procs = Vec::new();
    let scratch = std::env::temp_dir().join(format!("acr-bench-bridge-{}-{mode}", std::process::id()));
    let _ = std::fs::remove_dir_all(&scratch);
    std::fs::create_dir_all(&scratch)?;
    let stats_b = scratch.join("b.json");
    if bridged {
        // A free port of the link's own kind: QUIC is UDP.
        let port = if mode == "quic" {
            std::net::UdpSocket::bind("127.0.0.1:0")?.local_addr()?.port()
        } else {
            std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port()
        };
        let bin = env!("CARGO_BIN_EXE_bridge");
        let (endpoint, tls_a, tls_b) = if mode == "tls" || mode == "quic" {
            let certs = scratch.join("certs");
            let out = Command::new(bin).args(["certs", "--out", certs.to_str().unwrap(), "--hosts", "localhost,bench"]).output()?;
            anyhow::ensure!(out.status.success(), "bridge certs: {}", String::from_utf8_lossy(&out.stderr));
            let files = |h: &str| {
                vec![
                    "--tls-certificate".to_string(),
                    certs.join(format!("{h}.pem")).display().to_string(),
                    "--tls-private-key".into(),
                    certs.join(format!("{h}-key.pem")).display().to_string(),
                ]
            };
            // QUIC takes the same certificates (and the same mutual TLS) as the TLS link.
            (format!("{mode}/localhost:{port}"), files("localhost"), files("bench"))
        } else {
            (format!("tcp/127.0.0.1:{port}"), Vec::new(), Vec::new())
        };
        let log = std::env::var("BRIDGE_BENCH_LOG").unwrap_or_else(|_| "warn".into());
        let stderr = |side: &str| -> anyhow::Result<Stdio> {
            Ok(match logs {
                Some(dir) => {
                    std::fs::create_dir_all(dir)?;
                    Stdio::from(std::fs::File::create(dir.join(format!("{mode}-{side}.log")))?)
                }
                None => Stdio::inherit(),
            })
        };
        procs.push(Killed(
            Command::new(bin)
                .args(["learner-host", "--run-id", run.as_str(), "--listen", &endpoint])
                .args(&tls_a)
                .env("RUST_LOG", &log)
                .stdout(Stdio::null())
                .stderr(stderr("learner-host")?)
                .spawn()?,
        ));
        procs.push(Killed(
            Command::new(bin)
                .args(["actor-host", "--run-id", run.as_str(), "--host", "bench", "--connect", &endpoint])
                .args(&tls_b)
                .args(["--stats-file", stats_b.to_str().unwrap()])
                .env("ACR_IOX_NAMESPACE", &ns)
                .env("RUST_LOG", &log)
                .stdout(Stdio::null())
                .stderr(stderr("actor-host")?)
                .spawn()?,
        ));
    }
    let mut child = Command::new(std::env::current_exe()?);
    child.args(["--child", run.as_str(), "--chunks", &chunks.to_string(), "--rtt", &rtt.to_string(), "--weights", &weights.to_string()]);
    if bridged {
        child.env("ACR_IOX_NAMESPACE", &ns);
    }
    let child = child.stdout(Stdio::piped()).spawn()?;

    // 1. Throughput.
    let mut received = 0u64;
    let mut first: Option<Instant> = None;
    let mut last = Instant::now();
    let deadline = Instant::now() + Duration::from_secs(600 + chunks / 50_000);
    while received < chunks && Instant::now() < deadline {
        learner.wait(Duration::from_millis(100))?;
        // Exactly `chunks`: the round trips' chunks come right after.
        while received < chunks
            && let Some(c) = learner.try_recv_chunk()?
        {
            drop(c);
            received += 1;
            first.get_or_insert_with(Instant::now);
        }
        last = Instant::now();
    }
    let seconds = first.map_or(f64::NAN, |f| (last - f).as_secs_f64());
    let chunks_per_s = (received.saturating_sub(1)) as f64 / seconds;
    let seq_gaps = learner.stats().seq_gaps;

    // 2. Round trips: each chunk is answered with a control message.
    let mut answered = 0;
    while answered < rtt {
        learner.wait(Duration::from_millis(100))?;
        while let Some(c) = learner.try_recv_chunk()? {
            drop(c);
            learner.publish_control(Phase::Random, false, false)?;
            answered += 1;
        }
    }
    // 3. Weights: one snapshot at a time, the next once the actor says it holds it (a chunk).
    let values: Vec<f32> = (0..layout.len()).map(|i| ((i % 97) as f32 - 48.0) * 1e-3).collect();
    let mut published = Vec::new();
    for v in 1..=weights {
        let meta = WeightsMeta {
            weights_version: WeightsVersion(v),
            representation_version: RepresentationVersion(1),
            layout_id: LayoutId(layout.layout_id()),
            latent_dim: DIMS.latent_dim,
            b: 1.0,
        };
        published.push(monotonic_ns());
        learner.publish_weights(&meta, &values)?;
        loop {
            learner.wait(Duration::from_millis(100))?;
            if learner.try_recv_chunk()?.is_some() {
                break;
            }
        }
    }
    learner.publish_control(Phase::Random, false, true)?;
    let out = child.wait_with_output()?;
    anyhow::ensure!(out.status.success(), "the actor child failed");
    let line: serde_json::Value = serde_json::from_slice(&out.stdout)?;
    let mut rtts: Vec<f64> = line["rtt_us"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    rtts.sort_by(f64::total_cmp);
    let got: Vec<u64> = line["weights_ns"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
    let mut delays: Vec<f64> = got.iter().zip(&published).map(|(g, p)| (g - p) as f64 / 1e6).collect();
    delays.sort_by(f64::total_cmp);
    // Give the bridges a moment to see the shutdown and end on their own.
    let end = Instant::now() + Duration::from_secs(15);
    for p in &mut procs {
        while p.0.try_wait()?.is_none() && Instant::now() < end {
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    drop(procs);
    drop(learner);
    let b: serde_json::Value = std::fs::read(&stats_b).ok().and_then(|b| serde_json::from_slice(&b).ok()).unwrap_or_default();
    let _ = std::fs::remove_dir_all(&scratch);
    Ok(serde_json::json!({
        "link_drops": b["learner_host_lost"].as_u64().unwrap_or(0),
        "messages_resent": b["messages_resent"].as_u64().unwrap_or(0),
        "window_full": b["window_full"].as_u64().unwrap_or(0),
        "chunks_per_s": chunks_per_s,
        "received": received,
        "lost": chunks - received,
        "seq_gaps": seq_gaps,
        "rtt_p50_us": percentile(&rtts, 0.5),
        "rtt_p99_us": percentile(&rtts, 0.99),
        "weights_p50_ms": percentile(&delays, 0.5),
        "weights_max_ms": delays.last().copied().unwrap_or(f64::NAN),
    }))
}

/// The actor side, in its own process.
fn child(run: &str, chunks: u64, rtt: u64, weights: u64) -> anyhow::Result<()> {
    let run = RunId::new(run)?;
    let description = read_run_description(&run, Duration::from_secs(30)).map_err(|e| anyhow::anyhow!(e))?;
    let layout = description.layout();
    let spec = WeightsSpec { layout_id: LayoutId(layout.layout_id()), len: layout.len() };
    let mut config = ActorConfig::new(run, ActorId(0), DIMS, spec);
    config.connect_timeout = Duration::from_secs(30);
    let mut actor = ActorEndpoint::connect(config)?;
    let meta = |i: u64| ChunkMeta {
        env_idx: 0,
        episode_id: EpisodeId(0),
        chunk_idx: i as u32,
        policy_version: PolicyVersion::RANDOM,
        k_executed: 4,
        flags: ChunkFlags::RANDOM_PHASE,
    };
    for i in 0..chunks {
        let mut loan = actor.loan_chunk(meta(i))?;
        loan.writer().rewards_mut().fill(0.5);
        loan.send_batched()?;
        if i % 64 == 63 {
            actor.wake_learner()?;
        }
    }
    actor.wake_learner()?;
    let mut rtts = Vec::new();
    let mut last_seq = None;
    while let Some(c) = actor.try_recv_control()? {
        last_seq = Some(c.seq);
    }
    for i in 0..rtt {
        let start = Instant::now();
        actor.loan_chunk(meta(i))?.send()?;
        loop {
            actor.wait(Duration::from_millis(100))?;
            if let Some(c) = actor.try_recv_control()?
                && last_seq.is_none_or(|s| c.seq > s)
            {
                last_seq = Some(c.seq);
                break;
            }
        }
        rtts.push(start.elapsed().as_secs_f64() * 1e6);
    }
    let mut got = Vec::new();
    while (got.len() as u64) < weights {
        actor.wait(Duration::from_millis(100))?;
        if let Some(w) = actor.try_recv_weights()? {
            got.push(monotonic_ns());
            drop(w);
            actor.loan_chunk(meta(0))?.send()?;
        }
    }
    // Until the shutdown.
    loop {
        actor.wait(Duration::from_millis(100))?;
        if actor.try_recv_control()?.is_some_and(|c| c.shutdown) {
            break;
        }
    }
    println!("{}", serde_json::json!({ "rtt_us": rtts, "weights_ns": got }));
    Ok(())
}
