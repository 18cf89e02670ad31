//! Build-script helper shared by every crate of the workspace that produces binaries linking
//! libtorch (`mawm-core`'s unit tests, the `mawm` binary, the end-to-end tests).
//!
//! torch-sys tells the linker where libtorch is but sets no run-time search path, so a built
//! binary would need `LD_LIBRARY_PATH`. [`link_libtorch`] adds an rpath to the libtorch that was
//! linked, and links `libtorch_cuda.so` with `--no-as-needed` when the wheel has it, so the same
//! build uses a GPU where one exists.
//!
//! ```no_run
//! // build.rs
//! fn main() {
//!     mawm_build::link_libtorch();
//! }
//! ```
// The example is a build script, which needs its `fn main`.
#![allow(clippy::needless_doctest_main)]

use std::env;
use std::path::PathBuf;

/// Emits the `cargo:` lines that give this package's binaries, tests and benches an rpath to
/// libtorch and a hard dependency on `libtorch_cuda.so` when present.
pub fn link_libtorch() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    let Some(root) = env::var_os("LIBTORCH").map(PathBuf::from) else {
        println!("cargo:warning=LIBTORCH is not set; binaries will need LD_LIBRARY_PATH to find libtorch");
        return;
    };
    let lib = root.join("lib");
    // Resolve the .venv/libtorch link so the rpath names the real wheel folder.
    let lib = lib.canonicalize().unwrap_or(lib);
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    if lib.join("libtorch_cuda.so").exists() {
        // rustc passes --as-needed; libtorch_cuda is only reached through static registrars,
        // so without this the linker would drop it and CUDA would be invisible at run time.
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed");
        println!("cargo:rustc-link-arg=-L{}", lib.display());
        println!("cargo:rustc-link-arg=-ltorch_cuda");
        println!("cargo:rustc-link-arg=-Wl,--as-needed");
    }
}

/// Emits an rpath to the shared libpython of the interpreter PyO3 builds against
/// (`PYO3_PYTHON`, the project venv's python), so the embedded interpreter is the venv's base
/// and not whatever libpython the loader would find first.
pub fn link_libpython() {
    println!("cargo:rerun-if-env-changed=PYO3_PYTHON");
    let python = env::var("PYO3_PYTHON").unwrap_or_else(|_| "python3".to_string());
    let out = std::process::Command::new(&python)
        .args([
            "-c",
            "import sysconfig; print(sysconfig.get_config_var('LIBDIR') or '')",
        ])
        .output();
    match out {
        Ok(o) if o.status.success() => {
            let dir = String::from_utf8_lossy(&o.stdout).trim().to_string();
            if !dir.is_empty() {
                println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
            }
        }
        _ => println!("cargo:warning=could not ask {python} for its LIBDIR; run `make setup`"),
    }
}
