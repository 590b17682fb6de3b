//! `bkd-testsupport`: finds a Python that can `import torch`, for parity
//! tests and the tests' PyTorch comparisons. Every crate lists it as a
//! dev-dependency only; the `bkd` binary, which runs Python for `bkd
//! export` and `bkd bench models`, has its own locator (`bkd-cli`'s
//! `python` module) and does not link this crate.
//!
//! Order: `BKD_PYTHON` (a python executable); else `python3` with the torch
//! this crate was linked against put first on `PYTHONPATH` (when libtorch
//! came from a wheel, as the project's set-up installs it); else plain
//! `python3` (the `LIBTORCH_USE_PYTORCH` case).

use std::path::PathBuf;
use std::process::Command;

/// The `site-packages`-like folder holding the linked torch, if libtorch
/// came from a Python wheel (`<site>/torch/lib`; `BKD_LIBTORCH_LIB` is set
/// by this crate's build script, `build/torch_link.rs`).
pub fn linked_torch_site() -> Option<PathBuf> {
    let lib = PathBuf::from(option_env!("BKD_LIBTORCH_LIB")?);
    let torch = lib.parent()?;
    torch
        .join("__init__.py")
        .exists()
        .then(|| torch.parent().map(PathBuf::from))
        .flatten()
}

/// The folder `cargo xtask setup` installs PyPI's TensorBoard into
/// (`<cache>/torch-2.11.0/tensorboard/site`, beside the torch wheel's
/// `site`), if libtorch came from the set-up's wheel.
pub fn tensorboard_site() -> Option<PathBuf> {
    let site = linked_torch_site()?;
    Some(site.parent()?.join("tensorboard").join("site"))
}

/// A `Command` for a Python that imports the same torch this binary links.
/// The caller adds arguments; nothing is run here.
pub fn python_command() -> Command {
    if let Some(py) = std::env::var_os("BKD_PYTHON") {
        return Command::new(py);
    }
    let mut cmd = Command::new("python3");
    if let Some(site) = linked_torch_site() {
        let mut path = std::ffi::OsString::from(site.as_os_str());
        if let Some(old) = std::env::var_os("PYTHONPATH") {
            path.push(":");
            path.push(old);
        }
        cmd.env("PYTHONPATH", path).env("PYTHONNOUSERSITE", "1");
    }
    cmd
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn python_imports_linked_torch() {
        let out = python_command()
            .args(["-c", "import torch; print(torch.__version__)"])
            .output()
            .expect("python3 runs");
        assert!(
            out.status.success(),
            "python cannot import torch: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v = String::from_utf8_lossy(&out.stdout);
        assert!(v.starts_with("2.11.0"), "python torch is {v}");
    }
}
