//! Shared build script of every crate that links libtorch (body, avatargen, cli).
//!
//! Two things tch's own build leaves to us:
//! - an rpath to the libtorch it was built against, so the binary and the test
//!   executables run without the user exporting library paths (`LD_LIBRARY_PATH`, which
//!   the loader reads before the rpath, still points a binary at another torch's `lib`,
//!   e.g. a GPU machine's own install);
//! - `libtorch_cuda` kept as a needed library: nothing references its symbols directly
//!   (its CUDA hooks register themselves when it is loaded), so `--as-needed` would drop
//!   it and the binary would never see the GPU.
//!
//! `main` is public so that a crate with more to build (avatargen's c10d shim) can call
//! it from its own build script.

pub fn main() {
    println!("cargo:rerun-if-changed=../torch_link.rs");
    let Ok(lib_dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") else {
        return;
    };
    println!("cargo:rustc-link-arg=-Wl,-rpath,{lib_dir}");
    let target = std::env::var("TARGET").unwrap_or_default();
    let has_cuda = std::path::Path::new(&lib_dir)
        .join("libtorch_cuda.so")
        .exists();
    if target.contains("linux") && has_cuda {
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed,-ltorch_cuda,--as-needed");
    }
}
