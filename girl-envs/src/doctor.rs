//! `doctor()`: what the Python bridge needs, what is installed, which GL backend works, and
//! what to run to fix what is missing.
//!
//! It runs the venv's interpreter as a child process (never inside this process), so a
//! missing or crashing GL library cannot take the caller down, and it works whether or not
//! the crate was built with the `gymnasium` feature.

use std::fmt;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The Python packages the bridge pins (DESIGN.md decision 4), as `(pip name, version,
/// import name)`.
pub const PINS: [(&str, &str, &str); 10] = [
    ("numpy", "2.2.6", "numpy"),
    ("gymnasium", "1.4.0", "gymnasium"),
    ("mujoco", "3.3.0", "mujoco"),
    ("dm-control", "1.0.28", "dm_control"),
    ("shimmy", "2.0.1", "shimmy"),
    ("gymnasium-robotics", "1.4.2", "gymnasium_robotics"),
    ("metaworld", "3.1.1", "metaworld"),
    ("scikit-image", "0.25.2", "skimage"),
    ("PyOpenGL", "3.1.9", "OpenGL"),
    ("imageio", "2.37.0", "imageio"),
];

/// One package's state.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PackageStatus {
    /// The pip name.
    pub name: String,
    /// The pinned version.
    pub pinned: String,
    /// The installed version, if importable.
    pub installed: Option<String>,
}

/// One GL backend's state.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GlStatus {
    /// `egl` or `osmesa`.
    pub backend: String,
    /// Whether MuJoCo could create a context and render a frame with it.
    pub works: bool,
    /// The error, when it did not.
    pub detail: String,
}

/// What [`doctor`] found.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DoctorReport {
    /// Whether this build has the bridge (`--features gymnasium`).
    pub bridge_compiled: bool,
    /// The venv that was checked (from `VIRTUAL_ENV`, else `.venv` of the current folder).
    pub venv: PathBuf,
    /// The interpreter's version line, if it runs.
    pub python: Option<String>,
    /// Package states, in [`PINS`] order.
    pub packages: Vec<PackageStatus>,
    /// GL backends tried.
    pub gl: Vec<GlStatus>,
    /// Commands that would fix what is missing.
    pub fixes: Vec<String>,
}

impl DoctorReport {
    /// Whether everything the bridge needs is there and one GL backend works.
    pub fn ok(&self) -> bool {
        self.python.is_some()
            && self
                .packages
                .iter()
                .all(|p| p.installed.as_deref() == Some(p.pinned.as_str()))
            && self.gl.iter().any(|g| g.works)
    }

    /// The first GL backend that works.
    pub fn gl_backend(&self) -> Option<&str> {
        self.gl.iter().find(|g| g.works).map(|g| g.backend.as_str())
    }
}

impl fmt::Display for DoctorReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "girl-envs doctor")?;
        writeln!(f, "  native tasks: built in (rapier3d), nothing to install")?;
        writeln!(
            f,
            "  gymnasium bridge compiled: {}",
            if self.bridge_compiled {
                "yes"
            } else {
                "no (build with --features gymnasium)"
            }
        )?;
        writeln!(f, "  venv: {}", self.venv.display())?;
        writeln!(
            f,
            "  python: {}",
            self.python.as_deref().unwrap_or("not found")
        )?;
        for p in &self.packages {
            let state = match &p.installed {
                Some(v) if *v == p.pinned => "ok".to_string(),
                Some(v) => format!("installed {v}, pinned {}", p.pinned),
                None => "missing".to_string(),
            };
            writeln!(f, "  {:<20} {:<8} {state}", p.name, p.pinned)?;
        }
        for g in &self.gl {
            writeln!(
                f,
                "  MUJOCO_GL={:<7} {}",
                g.backend,
                if g.works {
                    "works".to_string()
                } else {
                    format!("fails: {}", g.detail)
                }
            )?;
        }
        if self.fixes.is_empty() {
            writeln!(f, "  everything is in place")?;
        } else {
            writeln!(f, "  to fix:")?;
            for x in &self.fixes {
                writeln!(f, "    {x}")?;
            }
        }
        Ok(())
    }
}

/// The venv the bridge uses: `VIRTUAL_ENV` if set, else `.venv` in the current folder.
pub fn venv_dir() -> PathBuf {
    std::env::var_os("VIRTUAL_ENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(".venv"))
}

fn python_in(venv: &Path) -> PathBuf {
    venv.join("bin").join("python")
}

fn run_py(python: &Path, code: &str, envs: &[(&str, &str)]) -> Result<String, String> {
    run_py_within(python, code, envs, crate::default_bridge_timeout())
}

/// Runs `code` in a child interpreter; a child still running at `deadline` is killed and the
/// call is an error saying so (a GL probe can hang in a broken driver).
fn run_py_within(
    python: &Path,
    code: &str,
    envs: &[(&str, &str)],
    deadline: Duration,
) -> Result<String, String> {
    let mut cmd = Command::new(python);
    cmd.arg("-c")
        .arg(code)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    for (k, v) in envs {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().map_err(|e| e.to_string())?;
    let drain = |pipe: Option<Box<dyn Read + Send>>| {
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            if let Some(mut p) = pipe {
                let _ = p.read_to_end(&mut buf);
            }
            String::from_utf8_lossy(&buf).into_owned()
        })
    };
    let out = drain(
        child
            .stdout
            .take()
            .map(|p| Box::new(p) as Box<dyn Read + Send>),
    );
    let err = drain(
        child
            .stderr
            .take()
            .map(|p| Box::new(p) as Box<dyn Read + Send>),
    );
    let start = Instant::now();
    let status = loop {
        match child.try_wait() {
            Ok(Some(status)) => break status,
            Ok(None) if start.elapsed() >= deadline => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(format!(
                    "the Python child did not finish within {:.1} s and was killed ({} sets the deadline)",
                    deadline.as_secs_f64(),
                    crate::BRIDGE_TIMEOUT_VAR
                ));
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(10)),
            Err(e) => return Err(e.to_string()),
        }
    };
    let (out, err) = (
        out.join().unwrap_or_default(),
        err.join().unwrap_or_default(),
    );
    if status.success() {
        Ok(out.trim().to_string())
    } else {
        Err(err.lines().last().unwrap_or("failed").trim().to_string())
    }
}

const GL_PROBE: &str = "import mujoco\nm = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=\"1\"/></worldbody></mujoco>')\nr = mujoco.Renderer(m, 16, 16)\nd = mujoco.MjData(m)\nmujoco.mj_forward(m, d)\nr.update_scene(d)\nprint(r.render().shape)";

/// Whether MuJoCo renders a frame with `backend` (`egl` or `osmesa`) in the venv's Python.
pub fn gl_probe(venv: &Path, backend: &str) -> bool {
    run_py(
        &python_in(venv),
        GL_PROBE,
        &[("MUJOCO_GL", backend), ("PYOPENGL_PLATFORM", backend)],
    )
    .is_ok()
}

/// Checks the venv, the pinned packages and the GL backends (see the module docs).
pub fn doctor() -> DoctorReport {
    let venv = venv_dir();
    let python = python_in(&venv);
    let version = run_py(&python, "import sys; print(sys.version.split()[0])", &[]).ok();
    let mut fixes = Vec::new();
    let mut packages = Vec::new();
    if version.is_some() {
        let names: Vec<String> = PINS.iter().map(|(n, _, _)| format!("'{n}'")).collect();
        let code = format!(
            "import importlib.metadata as m\nfor n in [{}]:\n    try: print(n, m.version(n))\n    except Exception: print(n, '-')",
            names.join(", ")
        );
        let out = run_py(&python, &code, &[]).unwrap_or_default();
        for (name, pin, _) in PINS {
            let installed = out
                .lines()
                .find_map(|l| l.strip_prefix(&format!("{name} ")))
                .filter(|v| *v != "-")
                .map(str::to_string);
            packages.push(PackageStatus {
                name: name.into(),
                pinned: pin.into(),
                installed,
            });
        }
    } else {
        for (name, pin, _) in PINS {
            packages.push(PackageStatus {
                name: name.into(),
                pinned: pin.into(),
                installed: None,
            });
        }
    }
    let mut gl = Vec::new();
    let mujoco_ok = packages
        .iter()
        .any(|p| p.name == "mujoco" && p.installed.is_some());
    for backend in ["egl", "osmesa"] {
        let (works, detail) = if mujoco_ok {
            let envs = [("MUJOCO_GL", backend), ("PYOPENGL_PLATFORM", backend)];
            match run_py(&python, GL_PROBE, &envs) {
                Ok(_) => (true, String::new()),
                Err(e) => (false, e),
            }
        } else {
            (false, "mujoco is not installed".to_string())
        };
        gl.push(GlStatus {
            backend: backend.into(),
            works,
            detail,
        });
    }
    let missing = version.is_none()
        || packages
            .iter()
            .any(|p| p.installed.as_deref() != Some(p.pinned.as_str()));
    if missing || !gl.iter().any(|g| g.works) {
        fixes.push("bash scripts/setup-python.sh   # creates .venv with the pins and installs the headless GL packages".into());
    }
    if !gl.iter().any(|g| g.works) {
        fixes.push(
            "apt-get install -y libegl1 libgl1 libosmesa6 libglfw3   # headless GL for MuJoCo"
                .into(),
        );
    }
    if !cfg!(feature = "gymnasium") {
        fixes.push("cargo build -p girl-envs --features gymnasium   # compile the bridge".into());
    }
    if std::env::var_os("VIRTUAL_ENV").is_none() {
        fixes.push(format!(
            "export VIRTUAL_ENV={}   # so the bridge finds the venv",
            venv.display()
        ));
    }
    DoctorReport {
        bridge_compiled: cfg!(feature = "gymnasium"),
        venv,
        python: version,
        packages,
        gl,
        fixes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hung_child_interpreter_is_killed_at_its_deadline() {
        let py = Path::new("python3");
        if run_py_within(py, "print(1)", &[], Duration::from_secs(60)).as_deref() != Ok("1") {
            eprintln!("no python3 on PATH; skipped");
            return;
        }
        let t = Instant::now();
        let e = run_py_within(
            py,
            "import time; time.sleep(30)",
            &[],
            Duration::from_millis(300),
        )
        .unwrap_err();
        assert!(t.elapsed() < Duration::from_secs(10), "{:?}", t.elapsed());
        assert!(e.contains("did not finish within 0.3 s"), "{e}");
        // a failing child still reports its last stderr line
        let e = run_py_within(py, "raise SystemExit('boom')", &[], Duration::from_secs(60));
        assert_eq!(e, Err("boom".into()));
    }

    #[test]
    fn a_missing_venv_is_reported_with_fixes() {
        let r = DoctorReport {
            bridge_compiled: false,
            venv: PathBuf::from("/nonexistent"),
            python: None,
            packages: PINS
                .iter()
                .map(|(n, p, _)| PackageStatus {
                    name: (*n).into(),
                    pinned: (*p).into(),
                    installed: None,
                })
                .collect(),
            gl: vec![GlStatus {
                backend: "egl".into(),
                works: false,
                detail: "x".into(),
            }],
            fixes: vec!["bash scripts/setup-python.sh".into()],
        };
        assert!(!r.ok());
        assert_eq!(r.gl_backend(), None);
        let s = r.to_string();
        assert!(
            s.contains("missing") && s.contains("setup-python.sh"),
            "{s}"
        );
    }
}
