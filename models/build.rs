//! Links gperftools' tcmalloc (the minimal build, `libtcmalloc_minimal.so.4`) into every binary
//! built with the `tch` feature, where this machine has it, so that its `malloc` takes the place
//! of glibc's for the whole process, libtorch included.
//!
//! libtorch asks for its tensors' and oneDNN's buffers through `posix_memalign`, which glibc
//! serves through a search of its bins, after merging its fast bins (`malloc_consolidate`):
//! ~15 % of a tiny VGGT forward+backward's main thread on the Zen 5 machines here. With tcmalloc
//! the tiny tch forward+backward measured 20 ms against 25–31 with glibc (alternated runs,
//! docs/benchmarks.md). Other backends allocate little through malloc per op and keep glibc.
//!
//! `R2E_TCH_MALLOC=glibc` at build time keeps glibc's malloc; without the library (Debian and
//! Ubuntu: `apt-get install libtcmalloc-minimal4`) the build warns and keeps it too.
//! `models::backend::allocator()` says at run time which one a process has.

use std::path::Path;

const LIB: &str = "libtcmalloc_minimal.so.4";

fn main() {
    println!("cargo:rerun-if-env-changed=R2E_TCH_MALLOC");
    println!("cargo:rerun-if-changed=build.rs");
    let tch = std::env::var_os("CARGO_FEATURE_TCH").is_some();
    let linux = std::env::var("CARGO_CFG_TARGET_OS").as_deref() == Ok("linux");
    if !tch || !linux || std::env::var("R2E_TCH_MALLOC").as_deref() == Ok("glibc") {
        return;
    }
    let dirs = ["/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib", "/usr/local/lib"];
    match dirs.iter().find(|d| Path::new(d).join(LIB).exists()) {
        Some(dir) => {
            // Relinked without it if the library goes away (the binary would not start).
            println!("cargo:rerun-if-changed={dir}/{LIB}");
            println!("cargo:rustc-link-search=native={dir}");
            // `verbatim`: the soname itself (the runtime package ships no unversioned .so).
            // Listed among the native libraries, before the C library, so the dynamic linker
            // finds its malloc first.
            println!("cargo:rustc-link-lib=dylib:+verbatim={LIB}");
            println!("cargo:rustc-env=R2E_TCMALLOC_LINKED={dir}/{LIB}");
        }
        None => println!(
            "cargo:warning=tch build without tcmalloc ({LIB} not found; `bash scripts/deps.sh --tch` installs it, then `touch models/build.rs` to relink): glibc's malloc is ~20 % slower on small tch steps"
        ),
    }
}
