//! With the `link` feature: finds liblcm with pkg-config and generates
//! bindings to `lcm/lcm.h`.

fn main() {
    println!("cargo:rerun-if-changed=wrapper.h");
    // Without `link` the crate declares nothing and needs no liblcm.
    #[cfg(feature = "link")]
    generate();
}

#[cfg(feature = "link")]
fn generate() {
    let lib = match pkg_config::Config::new()
        .atleast_version("1.3")
        .probe("lcm")
    {
        Ok(lib) => lib,
        Err(e) => {
            eprintln!(
                "lcm-sys: liblcm not found with pkg-config ({e}).\n\
                 Install it (Debian: apt-get install liblcm-dev libglib2.0-dev) \
                 or set PKG_CONFIG_PATH to the directory holding lcm.pc."
            );
            std::process::exit(1);
        }
    };
    let mut builder = bindgen::Builder::default()
        .header("wrapper.h")
        .allowlist_function("lcm_.*")
        .allowlist_type("lcm_.*")
        .allowlist_var("LCM_.*")
        .parse_callbacks(Box::new(bindgen::CargoCallbacks::new()));
    for path in &lib.include_paths {
        builder = builder.clang_arg(format!("-I{}", path.display()));
    }
    let bindings = match builder.generate() {
        Ok(b) => b,
        Err(e) => {
            eprintln!("lcm-sys: bindgen failed on lcm/lcm.h: {e} (is libclang-dev installed?)");
            std::process::exit(1);
        }
    };
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    if let Err(e) = bindings.write_to_file(out.join("bindings.rs")) {
        eprintln!("lcm-sys: cannot write bindings: {e}");
        std::process::exit(1);
    }
}
