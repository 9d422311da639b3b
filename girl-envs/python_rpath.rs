// Shared by the build scripts of girl-envs and of the root `girl` package (through
// `include!`): with the `gymnasium` feature, sets the rpath to the Python interpreter's LIBDIR.
// `workspace_venv` is the workspace's `.venv/bin/python` as the including package finds it.

fn set_python_rpath(workspace_venv: std::path::PathBuf) {
    println!("cargo:rerun-if-env-changed=PYO3_PYTHON");
    println!("cargo:rerun-if-env-changed=VIRTUAL_ENV");
    if std::env::var_os("CARGO_FEATURE_GYMNASIUM").is_none() {
        return;
    }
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
    let out = std::process::Command::new(&python)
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
        _ => println!(
            "cargo:warning=could not run {python} to find libpython's LIBDIR; set PYO3_PYTHON"
        ),
    }
}
