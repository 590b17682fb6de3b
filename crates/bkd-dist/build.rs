//! Compiles the c10d shim (`shim/dist.cpp`) against the libtorch that
//! torch-sys links (docs/distributed.md, "Building").
//!
//! torch-sys reports its library folder as `DEP_TCH_LIBTORCH_LIB`
//! (`links = "tch"`); its headers are beside it in `../include`. Gloo's
//! own headers are not shipped with the PyTorch wheel, so the shim builds
//! with the declaration-only stand-ins in `shim/gloo_decls/`.
//!
//! NCCL: `ProcessGroupNCCL.hpp` needs the CUDA runtime's, CCCL's (`nv/`),
//! `crt/` and NCCL's headers. The set-up's install has the runtime and NCCL
//! beside `torch/` in site-packages (`nvidia/cu13/include`,
//! `nvidia/nccl/include`, from the wheel's CUDA dependencies) and
//! `crt/` + `nv/` in `cuda-headers/` beside `site/` (`cargo xtask setup`
//! installs them); `BKD_CUDA_INCLUDE` / `BKD_NCCL_INCLUDE` (or
//! `CUDA_HOME`, a full toolkit) name other folders. With all found the shim
//! is built with NCCL (`BKD_WITH_NCCL`); without, or if that compile fails
//! (a warning says so), it is built with Gloo only, and NCCL groups fail at
//! run time with a message saying the build has none. `BKD_NO_NCCL=1`
//! forces the latter.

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
    for v in [
        "BKD_CUDA_INCLUDE",
        "BKD_NCCL_INCLUDE",
        "CUDA_HOME",
        "BKD_NO_NCCL",
    ] {
        println!("cargo:rerun-if-env-changed={v}");
    }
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
    let shim = |nccl: Option<&[PathBuf]>| {
        let mut build = cc::Build::new();
        if let Some(dirs) = nccl {
            for d in dirs {
                build.include(d);
            }
            build
                .define("BKD_WITH_NCCL", "1")
                .define("USE_C10D_NCCL", "1");
        }
        build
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
            .try_compile("bkd_dist_shim")
    };
    let mut nccl = nccl_includes(&root);
    if let Some(dirs) = &nccl
        && let Err(e) = shim(Some(dirs))
    {
        println!(
            "cargo:warning=bkd-dist: the shim did not compile with NCCL ({e}); building it with Gloo only"
        );
        nccl = None;
    }
    if nccl.is_none()
        && let Err(e) = shim(None)
    {
        panic!("bkd-dist: compiling shim/dist.cpp failed: {e}");
    }
    println!("cargo:rustc-link-search=native={}", lib.display());
    println!("cargo:rustc-link-lib=torch_cpu");
    println!("cargo:rustc-link-lib=c10");
    if nccl.is_some() {
        println!("cargo:rustc-link-lib=torch_cuda");
        println!("cargo:rustc-link-lib=c10_cuda");
    }
}

/// The include folders for the NCCL build, if all are found (see the
/// module docs); `root` is the libtorch folder (`…/site-packages/torch`).
fn nccl_includes(root: &std::path::Path) -> Option<Vec<PathBuf>> {
    if std::env::var("BKD_NO_NCCL").is_ok_and(|v| !v.is_empty() && v != "0") {
        return None;
    }
    // libtorch_cuda.so must be there to link the NCCL group.
    if !root.join("lib/libtorch_cuda.so").exists() {
        return None;
    }
    // `.libtorch` is a link into the cache: site-packages is the parent of
    // the real folder, the set-up's `cuda-headers/` is beside it.
    let real = std::fs::canonicalize(root).ok()?;
    let site = real.parent()?;
    let extra = site
        .parent()
        .map(|p| p.join("cuda-headers/nvidia/cu13/include"));
    let env_dir = |v: &str| std::env::var_os(v).map(PathBuf::from);
    let first = |cands: Vec<Option<PathBuf>>, file: &str| {
        cands.into_iter().flatten().find(|d| d.join(file).exists())
    };
    let cuda_home = env_dir("CUDA_HOME").map(|h| h.join("include"));
    let cuda = first(
        vec![
            env_dir("BKD_CUDA_INCLUDE"),
            cuda_home.clone(),
            Some(site.join("nvidia/cu13/include")),
        ],
        "cuda_runtime_api.h",
    )?;
    let crt = first(
        vec![Some(cuda.clone()), cuda_home.clone(), extra.clone()],
        "crt/host_config.h",
    )?;
    let cccl = first(vec![Some(cuda.clone()), cuda_home, extra], "nv/target")?;
    let nccl = first(
        vec![
            env_dir("BKD_NCCL_INCLUDE"),
            Some(site.join("nvidia/nccl/include")),
            Some(cuda.clone()),
        ],
        "nccl.h",
    )?;
    let mut dirs = vec![cuda, crt, cccl, nccl];
    dirs.dedup();
    Some(dirs)
}
