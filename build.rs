//! Build script of `dynland`: the link fix for Debian's libapriltag (see
//! `build_support/apriltag_debian.rs`).

include!("build_support/apriltag_debian.rs");

fn main() {
    // The runtime value (cargo sets it for build scripts): the compiled-in one is another
    // checkout's when two checkouts share a target directory and cargo reuses this script.
    let dir = std::path::PathBuf::from(
        std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_else(|| env!("CARGO_MANIFEST_DIR").into()),
    );
    link_debian_apriltag(&dir.join("build_support").join("matd_shim.c"));
}
