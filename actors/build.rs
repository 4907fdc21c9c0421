//! Makes this crate's binaries and tests find `libmujoco.so` at run time with nothing set by hand.
//!
//! `deploy/setup.sh` puts the library in `<repo>/.mujoco/lib` (and `.cargo/config.toml` points
//! mujoco-rs there for linking). Here we (1) give this crate's own binaries an rpath to that
//! folder (`$ORIGIN`-relative first, then absolute), so `target/*/actor` runs directly, also
//! from a checkout moved whole, and (2) copy the library into
//! `OUT_DIR` and name it as a native search path, which cargo puts on the library path of
//! `cargo run`, `cargo test` and `cargo nextest` for every crate that depends on this one.
use std::path::PathBuf;

fn main() {
    let manifest_dir = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap());
    let lib_dir = manifest_dir.join("../.mujoco/lib");
    let lib = lib_dir.join("libmujoco.so.3.17.0");
    println!("cargo::rerun-if-changed={}", lib.display());
    if !lib.is_file() {
        panic!(
            "{} is missing: run the set-up step `deploy/setup.sh` first (the README's commands do)",
            lib.display()
        );
    }
    let lib_dir = lib_dir.canonicalize().unwrap();
    // The binaries land in <target>/<profile>/ (OUT_DIR is <target>/<profile>/build/<pkg>/out):
    // first a RUNPATH relative to the binary, so that a checkout moved whole (or copied with
    // its .mujoco/) still finds its own library, then the absolute folder of this build.
    let out_dir = PathBuf::from(std::env::var("OUT_DIR").unwrap());
    if let Some(profile_dir) = out_dir.ancestors().nth(3).and_then(|d| d.canonicalize().ok())
        && let Some(relative) = relative_path(&profile_dir, &lib_dir)
    {
        println!("cargo::rustc-link-arg=-Wl,-rpath,$ORIGIN/{}", relative.display());
    }
    println!("cargo::rustc-link-arg=-Wl,-rpath,{}", lib_dir.display());

    let out_lib = PathBuf::from(std::env::var("OUT_DIR").unwrap()).join("mujoco");
    std::fs::create_dir_all(&out_lib).unwrap();
    for name in ["libmujoco.so.3.17.0", "libmujoco.so"] {
        let dst = out_lib.join(name);
        if !dst.exists() {
            std::fs::copy(&lib, &dst).unwrap();
        }
    }
    println!("cargo::rustc-link-search=native={}", out_lib.display());
}

/// `to` relative to `from` (both absolute and canonical): `../../.mujoco/lib`.
fn relative_path(from: &std::path::Path, to: &std::path::Path) -> Option<PathBuf> {
    let (f, t): (Vec<_>, Vec<_>) = (from.components().collect(), to.components().collect());
    let common = f.iter().zip(&t).take_while(|(a, b)| a == b).count();
    if common == 0 {
        return None;
    }
    let mut rel = PathBuf::new();
    for _ in common..f.len() {
        rel.push("..");
    }
    for c in &t[common..] {
        rel.push(c);
    }
    Some(rel)
}
