//! With the `gymnasium` feature: sets the rpath to the Python interpreter's LIBDIR, so that the
//! bridge loads the libpython it was linked against (not the system one). The interpreter is
//! `PYO3_PYTHON`, else `$VIRTUAL_ENV/bin/python`, else `.venv/bin/python` of the workspace, else
//! `python3`.

use std::path::PathBuf;
use std::process::Command;

fn main() {
    println!("cargo:rerun-if-env-changed=PYO3_PYTHON");
    println!("cargo:rerun-if-env-changed=VIRTUAL_ENV");
    if std::env::var_os("CARGO_FEATURE_GYMNASIUM").is_none() {
        return;
    }
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default());
    let workspace_venv = manifest.join("../../.venv/bin/python");
    let python = std::env::var("PYO3_PYTHON")
        .ok()
        .or_else(|| {
            std::env::var("VIRTUAL_ENV")
                .ok()
                .map(|v| format!("{v}/bin/python"))
        })
        .or_else(|| {
            workspace_venv
                .exists()
                .then(|| workspace_venv.display().to_string())
        })
        .unwrap_or_else(|| "python3".into());
    let out = Command::new(&python)
        .args([
            "-c",
            "import sysconfig; print(sysconfig.get_config_var('LIBDIR') or '')",
        ])
        .output();
    match out {
        Ok(o) if o.status.success() => {
            let libdir = String::from_utf8_lossy(&o.stdout).trim().to_string();
            if !libdir.is_empty() {
                println!("cargo:rustc-link-arg=-Wl,-rpath,{libdir}");
            }
        }
        _ => println!("cargo:warning=girl-envs: could not run {python} to find libpython's LIBDIR; set PYO3_PYTHON"),
    }
}
