//! Finding the project's venv and making the embedded interpreter use it.
//!
//! PyO3 embeds the libpython the binary was linked against (the venv's base interpreter,
//! found through an rpath). An embedded interpreter does not read `pyvenv.cfg`, so it would not
//! see the venv's packages; [`ProjectPython::activate`] adds the venv's `site-packages` with
//! `site.addsitedir` (absolute path, `.pth` files honoured) after checking that the running
//! interpreter is the venv's own version.

use std::path::{Path, PathBuf};

use pyo3::prelude::*;

/// Errors of the bridge's set-up.
#[derive(Debug, thiserror::Error)]
pub enum PythonError {
    #[error("no project venv found (looked in {looked}). Run `make setup` in the mawm repository, or set MAWM_VENV=/path/to/venv")]
    NoVenv { looked: String },
    #[error("venv {venv} was made for Python {venv_version}, but the embedded interpreter is {running}. Delete .venv and run `make setup`, then rebuild")]
    VersionMismatch {
        venv: PathBuf,
        venv_version: String,
        running: String,
    },
    #[error("python error: {0}")]
    Python(String),
}

impl From<PyErr> for PythonError {
    fn from(e: PyErr) -> Self {
        PythonError::Python(e.to_string())
    }
}

/// The project's venv, located on disk.
#[derive(Debug, Clone)]
pub struct ProjectPython {
    pub venv: PathBuf,
    pub site_packages: PathBuf,
    /// `version` from `pyvenv.cfg`, e.g. "3.11.7".
    pub version: String,
    /// `include-system-site-packages` from `pyvenv.cfg` (a venv's default: false).
    pub system_site_packages: bool,
}

impl ProjectPython {
    /// Candidates in order: `$MAWM_VENV`, then `.venv` of the repository this crate was built
    /// in (recorded at build time), then `.venv` next to the current directory.
    pub fn locate() -> Result<Self, PythonError> {
        let mut candidates: Vec<PathBuf> = Vec::new();
        if let Some(v) = std::env::var_os("MAWM_VENV") {
            candidates.push(PathBuf::from(v));
        }
        if let Some(root) = option_env!("MAWM_PROJECT_ROOT") {
            candidates.push(Path::new(root).join(".venv"));
        }
        if let Ok(cwd) = std::env::current_dir() {
            candidates.push(cwd.join(".venv"));
        }
        for c in &candidates {
            if let Some(found) = Self::inspect(c) {
                return Ok(found);
            }
        }
        let looked = candidates
            .iter()
            .map(|c| c.display().to_string())
            .collect::<Vec<_>>()
            .join(", ");
        Err(PythonError::NoVenv { looked })
    }

    fn inspect(venv: &Path) -> Option<Self> {
        let cfg = std::fs::read_to_string(venv.join("pyvenv.cfg")).ok()?;
        let version = cfg.lines().find_map(|l| {
            let (k, v) = l.split_once('=')?;
            let k = k.trim();
            (k == "version" || k == "version_info").then(|| v.trim().to_string())
        })?;
        let mut parts = version.split('.');
        let (major, minor) = (parts.next()?, parts.next()?);
        let site_packages = venv
            .join("lib")
            .join(format!("python{major}.{minor}"))
            .join("site-packages");
        let system_site_packages = cfg.lines().any(|l| {
            l.split_once('=').is_some_and(|(k, v)| {
                k.trim() == "include-system-site-packages" && v.trim().eq_ignore_ascii_case("true")
            })
        });
        site_packages.is_dir().then(|| Self {
            venv: venv.to_path_buf(),
            site_packages,
            version,
            system_site_packages,
        })
    }

    /// Checks the interpreter's version against the venv and adds its site-packages.
    pub fn activate(&self, py: Python<'_>) -> Result<(), PythonError> {
        let sys = py.import("sys")?;
        let running: String = sys.getattr("version")?.extract()?;
        let running = running.split_whitespace().next().unwrap_or("").to_string();
        let short = |v: &str| v.split('.').take(2).collect::<Vec<_>>().join(".");
        if short(&running) != short(&self.version) {
            return Err(PythonError::VersionMismatch {
                venv: self.venv.clone(),
                venv_version: self.version.clone(),
                running,
            });
        }
        let site = py.import("site")?;
        if !self.system_site_packages {
            // As the venv's own interpreter would: without the base interpreter's
            // site-packages, so that no package installed there shadows a pinned one.
            let mut base: Vec<String> = site.call_method0("getsitepackages")?.extract()?;
            if let Ok(user) = site
                .call_method0("getusersitepackages")
                .and_then(|u| u.extract::<String>())
            {
                base.push(user);
            }
            let path: Vec<String> = sys.getattr("path")?.extract()?;
            let keep: Vec<String> = path.into_iter().filter(|p| !base.contains(p)).collect();
            sys.setattr("path", keep)?;
        }
        site.call_method1(
            "addsitedir",
            (self.site_packages.to_string_lossy().to_string(),),
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_project_venv_and_imports_numpy_from_it() {
        let pp = ProjectPython::locate().expect("make setup creates .venv");
        assert!(pp.site_packages.ends_with("site-packages"));
        Python::attach(|py| {
            pp.activate(py).unwrap();
            let np = py.import("numpy").unwrap();
            let file: String = np.getattr("__file__").unwrap().extract().unwrap();
            assert!(
                file.starts_with(&*pp.site_packages.to_string_lossy()),
                "{file}"
            );
        });
    }

    #[test]
    fn missing_venv_names_the_set_up_command() {
        let dir = std::env::temp_dir().join("mawm-no-such-venv");
        assert!(ProjectPython::inspect(&dir).is_none());
        let err = PythonError::NoVenv {
            looked: dir.display().to_string(),
        }
        .to_string();
        assert!(err.contains("make setup"), "{err}");
    }
}
