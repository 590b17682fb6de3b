//! The project's runner: makes sure libtorch 2.11.0 is installed, then runs
//! cargo with it.
//!
//! ```text
//! cargo xtask setup            # install / find libtorch, link it as .libtorch
//! cargo xtask test [ARGS]      # setup, then `cargo test --workspace [ARGS]`
//! cargo xtask distill [ARGS]   # setup, then the main job: release `bkd distill`
//! cargo xtask demo [ARGS]      # setup, then the end-to-end demo (release build)
//! cargo xtask bkd ARGS         # setup, then `cargo run --release -p bkd-cli -- ARGS`
//! ```
//!
//! Where libtorch comes from, in order:
//! 1. `LIBTORCH_USE_PYTORCH` set: the `python3` on PATH must have torch 2.11.0
//!    (torch-sys then asks that Python itself).
//! 2. `LIBTORCH` set to a folder other than this checkout's `.libtorch`: it
//!    must be libtorch 2.11.0 (checked from `build-version` or `version.py`).
//! 3. Otherwise the machine-level cache
//!    `$BKD_CACHE_DIR` (default `$XDG_CACHE_HOME/bkd-rs` or `~/.cache/bkd-rs`)
//!    `/torch-2.11.0`, installed there on first use from PyPI's
//!    `torch==2.11.0` wheel with `python3 -m pip install --target`. The
//!    install goes into a temporary folder that is renamed into place only
//!    when complete, so an interrupted install is never mistaken for one.
//!
//! In cases 2 and 3 the ignored link `.libtorch` in the checkout is pointed at
//! the libtorch folder; `.cargo/config.toml` sets `LIBTORCH=.libtorch`, so
//! plain `cargo build/test/run` work afterwards, and every binary carries an
//! rpath to the real folder (see `build/torch_link.rs`).

use std::env;
use std::ffi::OsString;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};
use std::time::Instant;

/// The PyTorch version tch 0.24.0 is built for. Must equal torch-sys's pin.
const TORCH_VERSION: &str = "2.11.0";

type Res<T> = Result<T, String>;

fn main() -> ExitCode {
    let args: Vec<OsString> = env::args_os().skip(1).collect();
    match run(args) {
        Ok(code) => code,
        Err(msg) => {
            eprintln!("\nxtask: error: {msg}");
            ExitCode::from(2)
        }
    }
}

fn usage() -> String {
    "usage: cargo xtask <setup|test|distill|demo|bkd> [ARGS...]\n  \
     setup        install or find libtorch 2.11.0 and link it as .libtorch\n  \
     test ARGS    setup, then cargo test --workspace ARGS\n  \
     distill ARGS setup, then the main job (release bkd distill ARGS)\n  \
     demo ARGS    setup, then the end-to-end demo (release build)\n  \
     bkd ARGS     setup, then cargo run --release -p bkd-cli -- ARGS"
        .to_string()
}

fn run(args: Vec<OsString>) -> Res<ExitCode> {
    let Some(cmd) = args.first().and_then(|a| a.to_str()).map(str::to_string) else {
        return Err(usage());
    };
    let rest: Vec<OsString> = args[1..].to_vec();
    let root = workspace_root()?;
    match cmd.as_str() {
        "setup" => {
            let t = Instant::now();
            let lt = ensure_libtorch(&root)?;
            eprintln!(
                "xtask: libtorch {} ready at {} ({:.1} s)",
                TORCH_VERSION,
                lt.display(),
                t.elapsed().as_secs_f64()
            );
            Ok(ExitCode::SUCCESS)
        }
        "test" => {
            ensure_libtorch(&root)?;
            let mut a: Vec<OsString> = vec!["test".into(), "--workspace".into()];
            a.extend(rest);
            cargo(&root, a)
        }
        "bkd" => {
            ensure_libtorch(&root)?;
            let mut a: Vec<OsString> = ["run", "--release", "-p", "bkd-cli", "--"]
                .iter()
                .map(OsString::from)
                .collect();
            a.extend(rest);
            cargo(&root, a)
        }
        "distill" | "demo" => {
            ensure_libtorch(&root)?;
            let mut a: Vec<OsString> = ["run", "--release", "-p", "bkd-cli", "--", cmd.as_str()]
                .iter()
                .map(OsString::from)
                .collect();
            a.extend(rest);
            cargo(&root, a)
        }
        "-h" | "--help" | "help" => {
            println!("{}", usage());
            Ok(ExitCode::SUCCESS)
        }
        other => Err(format!("unknown command '{other}'\n{}", usage())),
    }
}

fn workspace_root() -> Res<PathBuf> {
    // xtask lives at <root>/xtask.
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    manifest
        .parent()
        .map(Path::to_path_buf)
        .ok_or_else(|| "cannot find the workspace root".to_string())
}

fn cargo(root: &Path, args: Vec<OsString>) -> Res<ExitCode> {
    let cargo = env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let status = Command::new(cargo)
        .args(&args)
        .current_dir(root)
        .status()
        .map_err(|e| format!("cannot run cargo: {e}"))?;
    Ok(match status.code() {
        Some(0) => ExitCode::SUCCESS,
        Some(c) => ExitCode::from(c.clamp(1, 255) as u8),
        None => ExitCode::from(1),
    })
}

/// Finds or installs libtorch 2.11.0; returns the libtorch folder (the one
/// holding `include/` and `lib/`).
fn ensure_libtorch(root: &Path) -> Res<PathBuf> {
    let link = root.join(".libtorch");
    if env::var_os("LIBTORCH_USE_PYTORCH").is_some() {
        let dir = python_torch_dir(Path::new("python3"), None).map_err(|e| {
            format!(
                "LIBTORCH_USE_PYTORCH is set, but {e}.\n  \
                 Fix: `pip install torch=={TORCH_VERSION}` for that python3, or unset \
                 LIBTORCH_USE_PYTORCH to let the set-up install its own copy."
            )
        })?;
        check_version(&dir)?;
        return Ok(dir);
    }
    if let Some(user) = env::var_os("LIBTORCH").map(PathBuf::from) {
        let ours = user == link || user == Path::new(".libtorch");
        if !ours {
            check_version(&user).map_err(|e| {
                format!(
                    "{e}\n  LIBTORCH={} is set by you. Fix: point it at libtorch {TORCH_VERSION}, \
                     or unset it to let the set-up install torch=={TORCH_VERSION} from PyPI \
                     into its cache.",
                    user.display()
                )
            })?;
            point_link(&link, &user)?;
            return Ok(user);
        }
    }
    let dir = cached_or_install()?;
    if let Some(install) = dir.parent().and_then(Path::parent) {
        ensure_cuda_headers(install);
        ensure_tensorboard(install);
    }
    point_link(&link, &dir)?;
    Ok(dir)
}

/// The CUDA toolkit's header-only packages that c10d's NCCL header needs
/// and the torch wheel's dependencies lack (`crt/`, and CCCL's `nv/`), at
/// the versions torch 2.11.0's `cuda-toolkit==13.0.2` pins.
const CUDA_HEADER_PACKAGES: [&str; 2] = ["nvidia-cuda-crt==13.0.88", "nvidia-cuda-cccl==13.0.85"];

/// Installs [`CUDA_HEADER_PACKAGES`] into `<install>/cuda-headers` once
/// (about 3 MB), so that bkd-dist builds its NCCL process group. Optional:
/// on failure it says so and the build goes on without NCCL.
fn ensure_cuda_headers(install: &Path) {
    let final_dir = install.join("cuda-headers");
    if final_dir.join("COMPLETE").exists() {
        return;
    }
    let partial = install.join(format!("cuda-headers.partial-{}", std::process::id()));
    let _ = fs::remove_dir_all(&partial);
    let warn = |why: String| {
        eprintln!(
            "xtask: warning: the CUDA headers for NCCL were not installed ({why}); \
             bkd-dist builds without its NCCL process group (Gloo only)"
        );
    };
    let Ok(python) = find_python() else {
        warn("no python3 with pip".into());
        return;
    };
    eprintln!(
        "xtask: installing the CUDA headers NCCL needs ({}) ...",
        CUDA_HEADER_PACKAGES.join(", ")
    );
    let status = pip_install(&python, &partial, &["--no-deps"], &CUDA_HEADER_PACKAGES);
    match status {
        Ok(s) if s.success() => {}
        Ok(s) => {
            let _ = fs::remove_dir_all(&partial);
            return warn(format!("pip: {s}"));
        }
        Err(e) => return warn(format!("cannot run pip: {e}")),
    }
    if let Err(e) = fs::write(
        partial.join("COMPLETE"),
        CUDA_HEADER_PACKAGES.join("\n") + "\n",
    ) {
        let _ = fs::remove_dir_all(&partial);
        return warn(format!("cannot write the COMPLETE marker: {e}"));
    }
    if fs::rename(&partial, &final_dir).is_err() {
        // Another process finished first (or the folder is in the way).
        let _ = fs::remove_dir_all(&partial);
    }
}

/// PyPI's TensorBoard, whose own event reader the TensorBoard test reads
/// our event files with (`crates/bkd-distill/tests/tensorboard.rs`), and
/// which serves `tensorboard --logdir runs/` (docs/training.md,
/// "TensorBoard").
const TENSORBOARD_PACKAGE: &str = "tensorboard==2.22.0";

/// Installs [`TENSORBOARD_PACKAGE`] with its dependencies into
/// `<install>/tensorboard` once (about 40 MB). On failure it says so; the
/// set-up goes on, and the TensorBoard test then fails naming this step.
fn ensure_tensorboard(install: &Path) {
    let final_dir = install.join("tensorboard");
    if final_dir.join("COMPLETE").exists() {
        return;
    }
    let partial = install.join(format!("tensorboard.partial-{}", std::process::id()));
    let _ = fs::remove_dir_all(&partial);
    let warn = |why: String| {
        eprintln!(
            "xtask: warning: {TENSORBOARD_PACKAGE} was not installed ({why});              the TensorBoard reader test will fail until `cargo xtask setup` installs it"
        );
    };
    let Ok(python) = find_python() else {
        warn("no python3 with pip".into());
        return;
    };
    eprintln!("xtask: installing {TENSORBOARD_PACKAGE} (its event reader, for the tests) ...");
    match pip_install(&python, &partial.join("site"), &[], &[TENSORBOARD_PACKAGE]) {
        Ok(s) if s.success() => {}
        Ok(s) => {
            let _ = fs::remove_dir_all(&partial);
            return warn(format!("pip: {s}"));
        }
        Err(e) => return warn(format!("cannot run pip: {e}")),
    }
    if let Err(e) = fs::write(partial.join("COMPLETE"), format!("{TENSORBOARD_PACKAGE}\n")) {
        let _ = fs::remove_dir_all(&partial);
        return warn(format!("cannot write the COMPLETE marker: {e}"));
    }
    if fs::rename(&partial, &final_dir).is_err() {
        let _ = fs::remove_dir_all(&partial);
    }
}

/// `python -m pip install --target target [extra] packages`, quietly
/// non-interactive; the exit status.
fn pip_install(
    python: &Path,
    target: &Path,
    extra: &[&str],
    packages: &[&str],
) -> std::io::Result<std::process::ExitStatus> {
    Command::new(python)
        .args([
            "-m",
            "pip",
            "install",
            "--no-input",
            "--disable-pip-version-check",
        ])
        .args(extra)
        .args(["--no-warn-script-location", "--target"])
        .arg(target)
        .args(packages)
        .status()
}

fn cache_root() -> Res<PathBuf> {
    if let Some(d) = env::var_os("BKD_CACHE_DIR") {
        return Ok(PathBuf::from(d));
    }
    if let Some(d) = env::var_os("XDG_CACHE_HOME") {
        return Ok(PathBuf::from(d).join("bkd-rs"));
    }
    match env::var_os("HOME") {
        Some(h) => Ok(PathBuf::from(h).join(".cache").join("bkd-rs")),
        None => Err("neither BKD_CACHE_DIR, XDG_CACHE_HOME nor HOME is set; \
                     set BKD_CACHE_DIR to a folder for the libtorch cache"
            .into()),
    }
}

/// `<cache>/torch-2.11.0/site/torch` once complete.
fn cached_or_install() -> Res<PathBuf> {
    let cache = cache_root()?;
    let final_dir = cache.join(format!("torch-{TORCH_VERSION}"));
    let torch_dir = final_dir.join("site").join("torch");
    if final_dir.join("COMPLETE").exists() {
        check_version(&torch_dir).map_err(|e| {
            format!(
                "{e}\n  The cache at {} is damaged. Fix: delete that folder and run the set-up again.",
                final_dir.display()
            )
        })?;
        return Ok(torch_dir);
    }
    if final_dir.exists() {
        return Err(format!(
            "{} exists but is not a complete install (no COMPLETE marker). \
             Fix: delete it and run the set-up again.",
            final_dir.display()
        ));
    }
    fs::create_dir_all(&cache)
        .map_err(|e| format!("cannot create the cache folder {}: {e}", cache.display()))?;
    let partial = cache.join(format!(
        "torch-{TORCH_VERSION}.partial-{}",
        std::process::id()
    ));
    let _ = fs::remove_dir_all(&partial);
    fs::create_dir_all(&partial)
        .map_err(|e| format!("cannot create {}: {e}", partial.display()))?;
    eprintln!(
        "xtask: installing torch=={TORCH_VERSION} from PyPI into {} (about 4.7 GB, once per machine)...",
        final_dir.display()
    );
    let t = Instant::now();
    let python = find_python()?;
    let status = pip_install(
        &python,
        &partial.join("site"),
        &[],
        &[&format!("torch=={TORCH_VERSION}")],
    )
    .map_err(|e| format!("cannot run {} -m pip: {e}", python.display()))?;
    if !status.success() {
        let _ = fs::remove_dir_all(&partial);
        return Err(format!(
            "pip could not install torch=={TORCH_VERSION} from PyPI ({status}).\n  \
             Check the network access to PyPI and the free disk space (~5 GB) under {}, then run \
             the set-up again. Or use a libtorch {TORCH_VERSION} you already have: \
             LIBTORCH=/path/to/libtorch, or LIBTORCH_USE_PYTORCH=1 with a python3 that has torch {TORCH_VERSION}.",
            cache.display()
        ));
    }
    let site = partial.join("site");
    let got = python_torch_dir(&python, Some(&site))?;
    check_version(&got)?;
    // Make torch-sys's own version check active on this folder: it reads
    // `build-version`, which libtorch zips have and wheels do not.
    let version = read_version(&got).unwrap_or_else(|| TORCH_VERSION.to_string());
    fs::write(got.join("build-version"), format!("{version}\n"))
        .map_err(|e| format!("cannot write build-version: {e}"))?;
    fs::write(partial.join("COMPLETE"), format!("torch {version}\n"))
        .map_err(|e| format!("cannot write the COMPLETE marker: {e}"))?;
    match fs::rename(&partial, &final_dir) {
        Ok(()) => {}
        Err(_) if final_dir.join("COMPLETE").exists() => {
            // Another process finished first; use its copy.
            let _ = fs::remove_dir_all(&partial);
        }
        Err(e) => return Err(format!("cannot move the install into place: {e}")),
    }
    eprintln!(
        "xtask: torch installed in {:.0} s",
        t.elapsed().as_secs_f64()
    );
    Ok(torch_dir)
}

fn find_python() -> Res<PathBuf> {
    for cand in ["python3", "python"] {
        if let Ok(out) = Command::new(cand).args(["-m", "pip", "--version"]).output()
            && out.status.success()
        {
            return Ok(PathBuf::from(cand));
        }
    }
    Err(format!(
        "no python3 with pip was found, and it is needed once to fetch torch=={TORCH_VERSION} from PyPI.\n  \
         Fix: install Python 3.10+ with pip (Debian: apt-get install python3-pip), or set \
         LIBTORCH=/path/to/libtorch-{TORCH_VERSION}."
    ))
}

/// Asks a python for its torch folder; with `site`, only that folder is searched.
fn python_torch_dir(python: &Path, site: Option<&Path>) -> Res<PathBuf> {
    let mut cmd = Command::new(python);
    if let Some(site) = site {
        cmd.env("PYTHONPATH", site).env("PYTHONNOUSERSITE", "1");
    }
    let out = cmd
        .args([
            "-c",
            "import os, torch; print(os.path.dirname(torch.__file__))",
        ])
        .output()
        .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        return Err(format!(
            "{} cannot import torch: {}",
            python.display(),
            err.lines().last().unwrap_or("")
        ));
    }
    let dir = String::from_utf8_lossy(&out.stdout).trim().to_string();
    Ok(PathBuf::from(dir))
}

/// The version of a libtorch folder: `build-version` (libtorch zips, and our
/// cache), else `version.py` (a Python wheel's torch folder).
fn read_version(dir: &Path) -> Option<String> {
    if let Ok(s) = fs::read_to_string(dir.join("build-version")) {
        return Some(s.trim().to_string());
    }
    let py = fs::read_to_string(dir.join("version.py")).ok()?;
    py.lines()
        .find_map(|l| l.strip_prefix("__version__ = "))
        .map(|v| v.trim().trim_matches(|c| c == '\'' || c == '"').to_string())
}

fn check_version(dir: &Path) -> Res<()> {
    if !dir.join("lib").is_dir() || !dir.join("include").is_dir() {
        return Err(format!(
            "{} is not a libtorch folder (it needs include/ and lib/)",
            dir.display()
        ));
    }
    match read_version(dir) {
        Some(v) if v.split('+').next() == Some(TORCH_VERSION) => Ok(()),
        Some(v) => Err(format!(
            "{} holds libtorch {v}, but this project is pinned to {TORCH_VERSION} (tch 0.24.0)",
            dir.display()
        )),
        None => Err(format!(
            "cannot tell the libtorch version of {} (no build-version or version.py)",
            dir.display()
        )),
    }
}

fn point_link(link: &Path, target: &Path) -> Res<()> {
    let target = fs::canonicalize(target)
        .map_err(|e| format!("cannot resolve {}: {e}", target.display()))?;
    if let Ok(cur) = fs::read_link(link)
        && cur == target
    {
        return Ok(());
    }
    if link.symlink_metadata().is_ok() {
        fs::remove_file(link)
            .map_err(|e| format!("cannot replace {} (remove it by hand): {e}", link.display()))?;
    }
    std::os::unix::fs::symlink(&target, link).map_err(|e| {
        format!(
            "cannot link {} -> {}: {e}",
            link.display(),
            target.display()
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fake_libtorch(version_file: Option<(&str, &str)>) -> tempdir::Dir {
        let d = tempdir::Dir::new();
        fs::create_dir_all(d.path().join("lib")).unwrap();
        fs::create_dir_all(d.path().join("include")).unwrap();
        if let Some((name, text)) = version_file {
            fs::write(d.path().join(name), text).unwrap();
        }
        d
    }

    #[test]
    fn accepts_2_11_from_zip_or_wheel() {
        let zip = fake_libtorch(Some(("build-version", "2.11.0+cpu\n")));
        assert!(check_version(zip.path()).is_ok());
        let wheel = fake_libtorch(Some(("version.py", "__version__ = '2.11.0+cu130'\n")));
        assert!(check_version(wheel.path()).is_ok());
    }

    #[test]
    fn wrong_version_says_what_it_found() {
        let d = fake_libtorch(Some(("build-version", "2.10.0+cpu")));
        let e = check_version(d.path()).unwrap_err();
        assert!(e.contains("2.10.0") && e.contains("2.11.0"), "{e}");
    }

    #[test]
    fn not_a_libtorch_folder() {
        let d = tempdir::Dir::new();
        let e = check_version(d.path()).unwrap_err();
        assert!(e.contains("not a libtorch folder"), "{e}");
        let d = fake_libtorch(None);
        let e = check_version(d.path()).unwrap_err();
        assert!(e.contains("cannot tell the libtorch version"), "{e}");
    }

    /// A tiny self-deleting temporary folder (xtask has no dependencies).
    mod tempdir {
        use std::path::{Path, PathBuf};
        use std::sync::atomic::{AtomicUsize, Ordering};

        pub struct Dir(PathBuf);
        static N: AtomicUsize = AtomicUsize::new(0);

        impl Dir {
            pub fn new() -> Self {
                let p = std::env::temp_dir().join(format!(
                    "xtask-test-{}-{}",
                    std::process::id(),
                    N.fetch_add(1, Ordering::SeqCst)
                ));
                std::fs::create_dir_all(&p).unwrap();
                Dir(p)
            }
            pub fn path(&self) -> &Path {
                &self.0
            }
        }

        impl Drop for Dir {
            fn drop(&mut self) {
                let _ = std::fs::remove_dir_all(&self.0);
            }
        }
    }
}
