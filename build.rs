//! Build script: link the embedded interpreter with an rpath to the libpython that PyO3 was configured
//! with (`PYO3_PYTHON`, the project's virtual environment; see the Makefile), so the `ropa` binary finds
//! it at run time without `LD_LIBRARY_PATH`; and remember that virtual environment
//! (`ROPA_BUILD_VENV`), so the binary finds its Python packages without `ROPA_VENV`; and embed the
//! meshed UR5 + 2F-85 model of the demo twin (`assets/robots/ur5/ur5_meshes.urdf` and its `meshes/`,
//! licences included) as a table of files (`$OUT_DIR/demo_model.rs`), so that `ropa demo-data` writes a
//! self-contained dataset and renders its truth wherever the binary runs.

use std::path::{Path, PathBuf};

fn files_below(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let mut paths: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
    paths.sort();
    for p in paths {
        if p.is_dir() {
            files_below(&p, out);
        } else {
            out.push(p);
        }
    }
}

/// `pub const DEMO_MODEL: &[(&str, &[u8])]`: the URDF, then every file below `meshes/`, by their
/// paths relative to the model's directory.
fn embed_demo_model() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/robots/ur5");
    println!(
        "cargo:rerun-if-changed={}",
        root.join("ur5_meshes.urdf").display()
    );
    println!("cargo:rerun-if-changed={}", root.join("meshes").display());
    let mut files = vec![root.join("ur5_meshes.urdf")];
    files_below(&root.join("meshes"), &mut files);
    let mut text = String::from("/// The demo twin's meshed model: (path relative to the model's directory, bytes).\npub const DEMO_MODEL: &[(&str, &[u8])] = &[\n");
    for f in &files {
        println!("cargo:rerun-if-changed={}", f.display());
        let rel = f
            .strip_prefix(&root)
            .unwrap_or(f)
            .to_string_lossy()
            .replace('\\', "/");
        text.push_str(&format!(
            "    ({rel:?}, include_bytes!({:?})),\n",
            f.display().to_string()
        ));
    }
    text.push_str("];\n");
    let out = std::env::var_os("OUT_DIR")
        .map(PathBuf::from)
        .unwrap_or_default();
    if let Err(e) = std::fs::write(out.join("demo_model.rs"), text) {
        println!("cargo:warning=cannot write demo_model.rs: {e}");
    }
}

fn main() {
    embed_demo_model();
    pyo3_build_config::add_libpython_rpath_link_args();
    println!("cargo:rerun-if-env-changed=PYO3_PYTHON");
    let venv = std::env::var_os("PYO3_PYTHON")
        .map(std::path::PathBuf::from)
        .and_then(|python| python.parent()?.parent().map(Path::to_path_buf))
        .filter(|dir| dir.join("pyvenv.cfg").is_file());
    if let Some(dir) = venv {
        println!("cargo:rustc-env=ROPA_BUILD_VENV={}", dir.display());
    }
}
