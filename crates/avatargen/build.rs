//! avatargen's build script: the shared libtorch linking of `../torch_link.rs`, plus the
//! C++ shims: over c10d (`csrc/process_group.cpp`), which distributed training calls,
//! and over ATen's generators (`csrc/random_stream.cpp`), for seeded streams of a
//! thread's own.
//!
//! The shim compiles against the headers of the very libtorch tch links. Gloo's own
//! headers are not in the torch wheel; `csrc/gloo_declarations` stands in for them (its
//! README says why that is sound). NCCL is compiled in only where it can be: a libtorch
//! with `libtorch_cuda`, NCCL's `nccl.h` and the CUDA runtime headers (the wheel's
//! `nvidia/*` packages; `AVATARGEN_CUDA_INCLUDE` adds folders, e.g. for `crt/` and
//! `nv/target`, which the CUDA wheels leave out). Why it was left out reaches the binary
//! as `AVATARGEN_NCCL_BUILD`, so a request for NCCL can say so.

#[path = "../torch_link.rs"]
mod torch_link;

use std::path::{Path, PathBuf};

fn main() {
    torch_link::main();
    println!("cargo:rerun-if-changed=csrc");
    println!("cargo:rerun-if-env-changed=AVATARGEN_CUDA_INCLUDE");
    let Ok(lib_dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") else {
        println!("cargo:rustc-env=AVATARGEN_NCCL_BUILD=no libtorch found by the build");
        return;
    };
    let lib_dir = PathBuf::from(lib_dir);
    let include = lib_dir.join("..").join("include");
    let mut build = cc::Build::new();
    build
        .cpp(true)
        .std("c++17")
        .file("csrc/process_group.cpp")
        .file("csrc/random_stream.cpp")
        .include("csrc/gloo_declarations")
        .define("_GLIBCXX_USE_CXX11_ABI", "1")
        .define("USE_C10D_GLOO", None)
        // libtorch's own headers warn by the hundred; the shim's own code stays checked.
        .flag("-isystem")
        .flag(include.to_str().expect("libtorch path is UTF-8"))
        .flag("-isystem")
        .flag(
            include
                .join("torch/csrc/api/include")
                .to_str()
                .expect("libtorch path is UTF-8"),
        );
    match nccl_includes(&lib_dir) {
        Ok(folders) => {
            build
                .define("AVATARGEN_WITH_NCCL", None)
                .define("USE_C10D_NCCL", None)
                .define("USE_CUDA", None)
                // One harmless warning from c10's CUDAEvent.h under GCC.
                .flag_if_supported("-Wno-interference-size");
            for folder in folders {
                build
                    .flag("-idirafter")
                    .flag(folder.to_str().expect("UTF-8 path"));
            }
            println!("cargo:rustc-link-lib=dylib=c10_cuda");
            println!("cargo:rustc-env=AVATARGEN_NCCL_BUILD=compiled in");
        }
        Err(why) => println!("cargo:rustc-env=AVATARGEN_NCCL_BUILD={why}"),
    }
    build.compile("avatargen_csrc");
    println!(
        "cargo:rustc-link-search=native={}",
        lib_dir.to_str().expect("UTF-8 path")
    );
    // The shim's undefined symbols are c10d's, in libtorch_cpu (with Gloo inside it).
    println!("cargo:rustc-link-lib=dylib=torch_cpu");
    println!("cargo:rustc-link-lib=dylib=c10");
}

/// The include folders NCCL's process group needs, or why this libtorch cannot have it.
fn nccl_includes(lib_dir: &Path) -> Result<Vec<PathBuf>, String> {
    if !lib_dir.join("libtorch_cuda.so").exists() {
        return Err("libtorch has no libtorch_cuda".into());
    }
    let site = lib_dir.join("..").join("..");
    let mut folders = vec![
        site.join("nvidia/nccl/include"),
        site.join("nvidia/cu13/include"),
        site.join("nvidia/cuda_runtime/include"),
    ];
    if let Ok(extra) = std::env::var("AVATARGEN_CUDA_INCLUDE") {
        folders.extend(std::env::split_paths(&extra));
    }
    folders.retain(|f| f.is_dir());
    for header in [
        "nccl.h",
        "cuda_runtime_api.h",
        "crt/host_config.h",
        "nv/target",
    ] {
        if !folders.iter().any(|f| f.join(header).exists()) {
            return Err(format!(
                "no {header} in the torch wheel's nvidia packages or AVATARGEN_CUDA_INCLUDE"
            ));
        }
    }
    Ok(folders)
}
