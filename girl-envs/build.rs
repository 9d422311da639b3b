//! With the `gymnasium` feature: sets the rpath to the Python interpreter's LIBDIR, so that the
//! bridge loads the libpython it was linked against (not the system one). The interpreter is
//! `PYO3_PYTHON`, else `$VIRTUAL_ENV/bin/python`, else `.venv/bin/python` of the workspace, else
//! `python3`.

include!("python_rpath.rs");

fn main() {
    let manifest =
        std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default());
    set_python_rpath(manifest.join("../.venv/bin/python"));
}
