//! Compiles the c10d shim (`shim/dist.cpp`) against the libtorch that
//! torch-sys links (docs/distributed.md, "Building").
//!
//! torch-sys reports its library folder as `DEP_TCH_LIBTORCH_LIB`
//! (`links = "tch"`); its headers are beside it in `../include`. Gloo's
//! own headers are not shipped with the PyTorch wheel, so the shim builds
//! with the declaration-only stand-ins in `shim/gloo_decls/`.

use std::path::PathBuf;

/// The workspace's libtorch linking (rpath, CUDA), shared by every crate
/// that links libtorch.
mod torch_link {
    include!("../../build/torch_link.rs");
    pub(super) fn link() {
        main()
    }
}

fn main() {
    torch_link::link();
    println!("cargo:rerun-if-changed=shim/dist.cpp");
    println!("cargo:rerun-if-changed=shim/gloo_decls");
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    println!("cargo:rerun-if-env-changed=LIBTORCH_CXX11_ABI");
    let lib = std::env::var("DEP_TCH_LIBTORCH_LIB")
        .map(PathBuf::from)
        .unwrap_or_else(|_| {
            panic!(
                "bkd-dist: torch-sys did not report its libtorch folder (DEP_TCH_LIBTORCH_LIB); \
                 set LIBTORCH to the libtorch folder (see README.md)"
            )
        });
    let root = lib
        .parent()
        .map(|p| p.to_path_buf())
        .unwrap_or_else(|| lib.clone());
    let include = root.join("include");
    let header = include.join("torch/csrc/distributed/c10d/ProcessGroupGloo.hpp");
    if !header.exists() {
        panic!(
            "bkd-dist: {} is missing: this libtorch has no c10d headers",
            header.display()
        );
    }
    let abi = std::env::var("LIBTORCH_CXX11_ABI").unwrap_or_else(|_| "1".into());
    cc::Build::new()
        .cpp(true)
        .file("shim/dist.cpp")
        .include("shim/gloo_decls")
        .include(&include)
        .include(include.join("torch/csrc/api/include"))
        .flag("-std=c++17")
        .flag(format!("-D_GLIBCXX_USE_CXX11_ABI={abi}"))
        .flag("-DGLOG_USE_GLOG_EXPORT")
        .flag_if_supported("-Wno-unused-parameter")
        .flag_if_supported("-Wno-deprecated-declarations")
        .warnings(false)
        .compile("bkd_dist_shim");
    println!("cargo:rustc-link-search=native={}", lib.display());
    println!("cargo:rustc-link-lib=torch_cpu");
    println!("cargo:rustc-link-lib=c10");
}
