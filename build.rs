//! With the `gymnasium` feature: the rpath to the Python interpreter's LIBDIR for the `girl`
//! binary and examples, as girl-envs' build script sets it for its own targets.

include!("girl-envs/python_rpath.rs");

fn main() {
    let manifest =
        std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default());
    set_python_rpath(manifest.join(".venv/bin/python"));
}
