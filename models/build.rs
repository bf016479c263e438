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
//!
//! With `tch` it also compiles `csrc/tch_conv.cpp`, the call into ATen's `convolution_backward`
//! that the tch convolution node makes (`src/nn/tch/conv.rs`), against the headers of the
//! libtorch torch-sys links (its `DEP_TCH_LIBTORCH_LIB`; the headers sit beside that `lib/`).

use std::path::Path;

const LIB: &str = "libtcmalloc_minimal.so.4";

fn main() {
    println!("cargo:rerun-if-env-changed=R2E_TCH_MALLOC");
    println!("cargo:rerun-if-changed=build.rs");
    let tch = std::env::var_os("CARGO_FEATURE_TCH").is_some();
    if tch {
        compile_conv_shim();
    }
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

#[cfg(feature = "tch")]
fn compile_conv_shim() {
    const SRC: &str = "csrc/tch_conv.cpp";
    println!("cargo:rerun-if-changed={SRC}");
    println!("cargo:rerun-if-env-changed=LIBTORCH_CXX11_ABI");
    let lib = std::env::var("DEP_TCH_LIBTORCH_LIB").expect("torch-sys names its libtorch lib dir");
    let include = Path::new(&lib).join("../include");
    assert!(
        include.join("ATen/ops/convolution_backward.h").exists(),
        "no ATen headers under {} (the libtorch torch-sys links has no include/)",
        include.display()
    );
    // The C++ ABI of libtorch 2.9's builds (torch-sys's default too; LIBTORCH_CXX11_ABI=0 for an
    // old-ABI build).
    let abi = std::env::var("LIBTORCH_CXX11_ABI").unwrap_or_else(|_| "1".into());
    cc::Build::new()
        .cpp(true)
        .pic(true)
        .std("c++17")
        .include(&include)
        .define("_GLIBCXX_USE_CXX11_ABI", abi.as_str())
        .define("GLOG_USE_GLOG_EXPORT", None)
        .warnings(false)
        .file(SRC)
        .compile("r2e2r_tch_conv");
}

#[cfg(not(feature = "tch"))]
fn compile_conv_shim() {}
