// Shared build-script part of tracc's crates that use a native part `cargo xtask setup`
// unpacks into `.deps/NAME-VERSION/` at the repository root (MuJoCo, three.js): where that
// folder is, and how a build script stops when something is missing.

/// The folder of a pinned native part: `$VAR` if set, else `.deps/NAME-VERSION` beside the
/// crate (`../.deps/` from its manifest).
pub fn folder(var: &str, name: &str, version: &str) -> std::path::PathBuf {
    println!("cargo:rerun-if-env-changed={var}");
    match std::env::var(var) {
        Ok(dir) => std::path::PathBuf::from(dir),
        Err(_) => std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default())
            .join("..")
            .join(".deps")
            .join(format!("{name}-{version}")),
    }
}

/// Stop the build with `msg` (what is missing and the command that installs it).
pub fn fail(msg: &str) -> ! {
    eprintln!("\nerror: {msg}\n");
    std::process::exit(1);
}
