//! Without any usable backend, the context fails with an error that names the package to install.
#![allow(clippy::panic)] // test code
//! Its own test binary, because it sets WGPU_BACKEND for the whole process.

#[test]
fn missing_adapter_error_names_mesa_vulkan_drivers() {
    // Metal does not exist on Linux/Windows, so no adapter can be found.
    std::env::set_var("WGPU_BACKEND", "metal");
    if cfg!(target_os = "macos") {
        return;
    }
    match ropa::render::RenderContext::new() {
        Ok(_) => panic!("an adapter was found with WGPU_BACKEND=metal"),
        Err(err) => {
            let msg = err.to_string();
            assert!(msg.contains("mesa-vulkan-drivers"), "{msg}");
            assert!(msg.contains("WGPU_BACKEND"), "{msg}");
        }
    }
}
