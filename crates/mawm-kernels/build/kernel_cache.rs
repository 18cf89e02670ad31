//! The fused kernels' objects, compiled once per set of inputs and reused by every run of this
//! build script that has the same inputs.
//!
//! Cargo runs this script again, in a fresh `OUT_DIR`, for each build of mawm-core that it keeps
//! apart: `cargo clippy` (a workspace member built through clippy's wrapper is a different
//! artifact), the crate as a dependency outside the workspace (`scripts/check-embed.sh`), a test
//! build after a plain one with other features. Each of those recompiled the same C++ (~48 s of
//! compiler time: the glue includes libtorch's headers). Here the objects go to a folder of the
//! target directory named by a hash of everything that decides their bytes: the compiler, its
//! version and its full command line (flags from the build and from `CXXFLAGS` and the like), the
//! sources, the libtorch headers' version and configuration, and the environment variables that
//! steer the compiler's search paths. A run whose hash has a folder archives those objects
//! instead of compiling. (No crate does this for a build script; ccache and sccache are programs
//! a user would have to install.)

use std::collections::hash_map::DefaultHasher;
use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};

/// Cached entries kept per library (the newest); older ones are removed after a compile.
const KEEP: usize = 4;

/// Compiles `build`'s files into `lib<name>.a` in `OUT_DIR` and emits the `cargo:` lines that
/// link it, as `cc::Build::compile` does, reusing the objects of an earlier run with the same
/// inputs. `sources` are every file the objects depend on (headers included); `extra` is
/// anything else that changes them (the libtorch headers' identity).
pub fn compile(build: &cc::Build, name: &str, sources: &[PathBuf], extra: &[u8]) {
    let objects = match entry_dir(build, name, sources, extra) {
        Some(dir) => cached_or_compiled(build, name, &dir),
        None => build.compile_intermediates(),
    };
    let library = build.create_archive(name, &objects);
    cc::emit_link_directives(build, library);
}

/// The cache folder for these inputs, or `None` where the target directory cannot be found
/// (an `OUT_DIR` not laid out as `<profile>/build/<unit>/out`) or an input cannot be read.
fn entry_dir(build: &cc::Build, name: &str, sources: &[PathBuf], extra: &[u8]) -> Option<PathBuf> {
    let out = PathBuf::from(std::env::var_os("OUT_DIR")?);
    let build_dir = out.parent()?.parent()?;
    if build_dir.file_name()? != "build" {
        return None;
    }
    let root = build_dir.parent()?.join("mawm-kernels-cache");
    let tool = build.try_get_compiler().ok()?;
    let mut h = DefaultHasher::new();
    name.hash(&mut h);
    tool.path().hash(&mut h);
    tool.args().hash(&mut h);
    let version = tool.to_command().arg("--version").output().ok()?;
    version.stdout.hash(&mut h);
    std::env::var_os("TARGET").hash(&mut h);
    // The compiler's own search paths (cc asks cargo to rerun when they change, but only when
    // it compiles).
    for var in [
        "CPATH",
        "CPLUS_INCLUDE_PATH",
        "C_INCLUDE_PATH",
        "COMPILER_PATH",
        "GCC_EXEC_PREFIX",
    ] {
        println!("cargo:rerun-if-env-changed={var}");
        std::env::var_os(var).hash(&mut h);
    }
    for f in sources {
        f.hash(&mut h);
        std::fs::read(f).ok()?.hash(&mut h);
    }
    extra.hash(&mut h);
    Some(root.join(format!("{name}-{:016x}", h.finish())))
}

/// The objects in `dir` if an earlier run stored them there; otherwise compiles them (into
/// `OUT_DIR`), stores copies in `dir` (written aside, then renamed into place, so a concurrent
/// build never sees half an entry) and prunes old entries. Storing is best effort.
fn cached_or_compiled(build: &cc::Build, name: &str, dir: &Path) -> Vec<PathBuf> {
    if let Some(objects) = stored_objects(dir) {
        // Not a cargo directive: kept in the build script's output (`cargo build -vv` shows it).
        println!("mawm-core: fused kernels reused from {}", dir.display());
        return objects;
    }
    let objects = build.compile_intermediates();
    let _ = store(dir, &objects);
    if let Some(root) = dir.parent() {
        prune(root, name);
    }
    objects
}

/// The entry's objects in the order they were compiled, from its manifest.
fn stored_objects(dir: &Path) -> Option<Vec<PathBuf>> {
    let list = std::fs::read_to_string(dir.join("objects")).ok()?;
    let objects: Vec<PathBuf> = list.lines().map(|l| dir.join(l)).collect();
    (!objects.is_empty() && objects.iter().all(|o| o.is_file())).then_some(objects)
}

fn store(dir: &Path, objects: &[PathBuf]) -> std::io::Result<()> {
    let parent = dir.parent().ok_or(std::io::ErrorKind::NotFound)?;
    std::fs::create_dir_all(parent)?;
    let tmp = parent.join(format!(".tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir(&tmp)?;
    let mut list = String::new();
    for o in objects {
        let file = o.file_name().ok_or(std::io::ErrorKind::InvalidInput)?;
        std::fs::copy(o, tmp.join(file))?;
        list.push_str(&file.to_string_lossy());
        list.push('\n');
    }
    std::fs::write(tmp.join("objects"), list)?;
    // Another build may have stored the same entry meanwhile: then keep that one.
    if std::fs::rename(&tmp, dir).is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    Ok(())
}

/// Removes all but the [`KEEP`] newest entries of library `name` from the cache folder `root`.
fn prune(root: &Path, name: &str) {
    let prefix = format!("{name}-");
    let Ok(read) = std::fs::read_dir(root) else {
        return;
    };
    let mut entries: Vec<(std::time::SystemTime, PathBuf)> = read
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .filter_map(|e| Some((e.metadata().ok()?.modified().ok()?, e.path())))
        .collect();
    entries.sort_by_key(|e| std::cmp::Reverse(e.0));
    for (_, old) in entries.into_iter().skip(KEEP) {
        let _ = std::fs::remove_dir_all(old);
    }
}
