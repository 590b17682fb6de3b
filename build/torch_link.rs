// Shared by the build scripts of every crate that links libtorch (included
// with `include!`). torch-sys's own link flags do not reach the final
// binaries and test executables of downstream crates, so each such crate:
// - adds an rpath to the real libtorch lib folder, so nothing needs
//   LD_LIBRARY_PATH;
// - links libtorch_cuda with --no-as-needed when the build has CUDA, so that
//   its static initialisers run and `Cuda::is_available()` tells the truth
//   (otherwise the linker drops the unused library and CUDA silently reads as
//   absent).
// The folder is found the way torch-sys finds it: LIBTORCH_USE_PYTORCH (ask
// python3), else LIBTORCH_LIB or LIBTORCH (set to `.libtorch` by
// .cargo/config.toml; `cargo xtask setup` creates that link).

fn libtorch_lib_dir() -> Option<std::path::PathBuf> {
    use std::path::PathBuf;
    for v in ["LIBTORCH", "LIBTORCH_LIB", "LIBTORCH_USE_PYTORCH"] {
        println!("cargo:rerun-if-env-changed={v}");
    }
    if std::env::var_os("LIBTORCH_USE_PYTORCH").is_some() {
        let py = if std::env::var_os("VIRTUAL_ENV").is_some() { "python" } else { "python3" };
        let out = std::process::Command::new(py)
            .args(["-c", "from torch.utils import cpp_extension as c; print(c.library_paths()[0])"])
            .output()
            .ok()?;
        let s = String::from_utf8_lossy(&out.stdout).trim().to_string();
        return (!s.is_empty()).then(|| PathBuf::from(s));
    }
    let base = std::env::var_os("LIBTORCH_LIB").or_else(|| std::env::var_os("LIBTORCH"))?;
    Some(PathBuf::from(base).join("lib"))
}

fn main() {
    let Some(lib) = libtorch_lib_dir() else {
        println!(
            "cargo:warning=libtorch not configured: run `cargo xtask setup` first (see README)"
        );
        return;
    };
    println!("cargo:rerun-if-changed={}", lib.display());
    let lib = std::fs::canonicalize(&lib).unwrap_or(lib);
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    println!("cargo:rustc-env=BKD_LIBTORCH_LIB={}", lib.display());
    if lib.join("libtorch_cuda.so").exists() {
        println!("cargo:rustc-link-arg=-L{}", lib.display());
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed");
        println!("cargo:rustc-link-arg=-ltorch_cuda");
        println!("cargo:rustc-link-arg=-Wl,--as-needed");
    }
}
