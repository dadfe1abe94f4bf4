//! Build script of `dynland-tools`: it links the app's vision (Debian's libapriltag) into its
//! binary and tests; the link fix is shared with the app (see `build_support/apriltag_debian.rs`
//! at the workspace root).

include!("../build_support/apriltag_debian.rs");

fn main() {
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    link_debian_apriltag(&dir.join("..").join("build_support").join("matd_shim.c"));
}
