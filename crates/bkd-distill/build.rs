//! Links libtorch into this crate's binaries and tests (rpath, CUDA; see
//! build/torch_link.rs), and records the commit the crate is built from
//! as `BKD_BUILD_COMMIT` (what `run.json` and `eval.json` report): the
//! `git rev-parse HEAD` of this checkout, with `-dirty` when tracked files
//! differ from it, or `unknown` outside a git checkout.

mod torch_link {
    include!("../../build/torch_link.rs");

    pub fn link() {
        main()
    }
}

fn git(dir: &std::path::Path, args: &[&str]) -> Option<String> {
    let out = std::process::Command::new("git")
        .args(args)
        .current_dir(dir)
        .output()
        .ok()
        .filter(|o| o.status.success())?;
    Some(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn build_commit() {
    let crate_dir =
        std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default());
    let workspace = crate_dir.join("../..");
    // Re-run when HEAD moves or the index changes (a commit, a checkout),
    // and when any source of the workspace changes (the dirty flag).
    if let Some(git_dir) = git(&crate_dir, &["rev-parse", "--absolute-git-dir"]) {
        let git_dir = std::path::PathBuf::from(git_dir);
        for f in ["HEAD", "index", "packed-refs", "refs/heads"] {
            let p = git_dir.join(f);
            if p.exists() {
                println!("cargo:rerun-if-changed={}", p.display());
            }
        }
    }
    for f in ["crates", "tests", "Cargo.toml", "Cargo.lock"] {
        let p = workspace.join(f);
        if p.exists() {
            println!("cargo:rerun-if-changed={}", p.display());
        }
    }
    let commit = match git(&crate_dir, &["rev-parse", "HEAD"]).filter(|s| !s.is_empty()) {
        None => "unknown".to_string(),
        Some(head) => {
            let dirty = git(
                &crate_dir,
                &["status", "--porcelain", "--untracked-files=no"],
            )
            .is_some_and(|s| !s.is_empty());
            if dirty { format!("{head}-dirty") } else { head }
        }
    };
    println!("cargo:rustc-env=BKD_BUILD_COMMIT={commit}");
}

fn main() {
    torch_link::link();
    build_commit();
}
