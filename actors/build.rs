//! Makes this crate's binaries and tests find `libmujoco.so` at run time with nothing set by hand.
//!
//! `deploy/setup.sh` puts the library in `<repo>/.mujoco/lib` (and `.cargo/config.toml` points
//! mujoco-rs there for linking). Here we (1) give this crate's own binaries an rpath to that
//! folder, so `target/*/actor` and `target/*/learner` run directly, and (2) copy the library into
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
