//! Build script: link the embedded interpreter with an rpath to the libpython that PyO3 was configured
//! with (`PYO3_PYTHON`, the project's virtual environment; see the Makefile), so the `ropa` binary finds
//! it at run time without `LD_LIBRARY_PATH`.

fn main() {
    pyo3_build_config::add_libpython_rpath_link_args();
    println!("cargo:rerun-if-env-changed=PYO3_PYTHON");
}
