//! The backend a binary compiled in, picked by this crate's cargo features, which the binaries'
//! own `flex` (default) / `wgpu` / `cuda` / `tch` features turn on: `cuda` > `tch` > `wgpu` >
//! `flex`. The library itself enables none; this module exists only when one is enabled.

#[cfg(feature = "cuda")]
pub type Inner = burn::backend::Cuda;
#[cfg(feature = "cuda")]
pub const NAME: &str = "cuda";

#[cfg(all(feature = "tch", not(feature = "cuda")))]
pub type Inner = burn::backend::LibTorch;
#[cfg(all(feature = "tch", not(feature = "cuda")))]
pub const NAME: &str = "tch";

#[cfg(all(feature = "wgpu", not(any(feature = "cuda", feature = "tch"))))]
pub type Inner = burn::backend::Wgpu;
#[cfg(all(feature = "wgpu", not(any(feature = "cuda", feature = "tch"))))]
pub const NAME: &str = "wgpu";

#[cfg(all(feature = "flex", not(any(feature = "cuda", feature = "tch", feature = "wgpu"))))]
pub type Inner = burn::backend::Flex;
#[cfg(all(feature = "flex", not(any(feature = "cuda", feature = "tch", feature = "wgpu"))))]
pub const NAME: &str = "flex";

pub type Train = burn::backend::Autodiff<Inner>;

/// A start-up hint for the tch backend: libgomp's default spin (`GOMP_SPINCOUNT` 300 000) keeps
/// libtorch's idle OpenMP worker busy on the core that the gemm crate's second thread needs
/// (docs/backends.md: the mid VGGT forward+backward 11.2 s against 7.3 s); `None` when either
/// libgomp variable is set or the backend is not tch. libgomp reads them at load time, so only
/// the environment can set them.
pub fn spin_hint() -> Option<&'static str> {
    let unset = |k: &str| std::env::var_os(k).is_none();
    (NAME == "tch" && unset("GOMP_SPINCOUNT") && unset("OMP_WAIT_POLICY")).then_some(
        "tch on the CPU runs faster with GOMP_SPINCOUNT=3000 in the environment (libgomp's default spin takes the core the gemm crate's threads need; docs/backends.md)",
    )
}

/// Keeps glibc's malloc from handing freed tensor memory back to the kernel after every op.
/// By default it trims the heap top once 2× its (dynamic) mmap threshold lies free and maps
/// larger blocks afresh, so the next step's tensors fault their pages in again: the kernel's
/// page-fault and zeroing paths took ~10 % of a tiny recon step on tch. With the mmap threshold
/// fixed at its maximum (32 MiB) and a 1 GiB trim threshold the tiny tch recon step measured
/// 136 ms against 159 and the mid one 7.5–8.1 s against 9.5–9.9 s, at the same peak memory
/// (docs/benchmarks.md). Both backends' tensors and libtorch's go through this malloc.
/// Leaves the defaults when `MALLOC_MMAP_THRESHOLD_`, `MALLOC_TRIM_THRESHOLD_`, `MALLOC_TOP_PAD_`
/// or `GLIBC_TUNABLES` is set (the user chose), or `R2E_MALLOC=default`. Returns whether it
/// changed them. Call it first thing in `main`, before the model's tensors exist.
pub fn tune_allocator() -> bool {
    let tuned = set_malloc_thresholds();
    TUNED.store(tuned, std::sync::atomic::Ordering::Relaxed);
    tuned
}

static TUNED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Whether `tune_allocator` changed malloc's thresholds in this process.
pub fn allocator_tuned() -> bool {
    TUNED.load(std::sync::atomic::Ordering::Relaxed)
}

/// Which malloc this process runs, in words: tcmalloc (linked into tch builds by
/// `models/build.rs`, or preloaded) or glibc's, with the thresholds `tune_allocator` set or its
/// defaults.
pub fn allocator() -> &'static str {
    match (tcmalloc_loaded(), TCMALLOC_LINKED.is_some()) {
        (true, true) => "tcmalloc (linked)",
        (true, false) => "tcmalloc (preloaded)",
        _ if allocator_tuned() => "glibc malloc, mmap threshold 32 MiB, trim threshold 1 GiB",
        _ => "glibc malloc, its defaults",
    }
}

/// The tcmalloc library `models/build.rs` linked into this build, if it did.
pub const TCMALLOC_LINKED: Option<&str> = option_env!("R2E_TCMALLOC_LINKED");

/// Whether `malloc` resolves to a tcmalloc library in this process (the object that defines the
/// symbol the dynamic linker hands out, by `dladdr`).
pub fn tcmalloc_loaded() -> bool {
    static LOADED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *LOADED.get_or_init(|| malloc_provider().is_some_and(|f| f.contains("libtcmalloc")))
}

/// The file of the shared object whose `malloc` this process calls.
pub fn malloc_provider() -> Option<String> {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: dlsym and dladdr only read the dynamic linker's tables; `info` is written by
        // dladdr before it is read, and `dli_fname` points into the link map, alive for the process.
        unsafe {
            let sym = libc::dlsym(libc::RTLD_DEFAULT, c"malloc".as_ptr());
            let mut info: libc::Dl_info = std::mem::zeroed();
            if sym.is_null() || libc::dladdr(sym, &mut info) == 0 || info.dli_fname.is_null() {
                return None;
            }
            Some(std::ffi::CStr::from_ptr(info.dli_fname).to_string_lossy().into_owned())
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    None
}

fn set_malloc_thresholds() -> bool {
    // tcmalloc replaces glibc's malloc; glibc's thresholds would not apply to anything.
    if tcmalloc_loaded() {
        return false;
    }
    let set = |k: &str| std::env::var_os(k).is_some();
    let chosen = ["MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_", "GLIBC_TUNABLES"];
    if chosen.iter().any(|k| set(k)) || std::env::var("R2E_MALLOC").as_deref() == Ok("default") {
        return false;
    }
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only sets malloc's parameters; both values are within glibc's limits
        // (the mmap threshold may not exceed 32 MiB on 64-bit targets).
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20) == 1 && libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    false
}

/// The device of the compiled-in backend (`Inner` or `Train`, which share it): its default —
/// flex: the CPU; wgpu: the best adapter (lavapipe on a CPU-only machine); cuda: GPU 0 — except
/// that `tch` takes GPU 0 when libtorch sees one (burn-tch's default is the CPU, which left a
/// GPU idle), and `R2E_DEVICE` (`cpu`, `cuda` or `cuda:N`) picks one on `tch` and `cuda`.
pub fn device<B>() -> B::Device
where
    B: burn::tensor::backend::BackendTypes<Device = burn::tensor::Device<Inner>>,
{
    let want = std::env::var("R2E_DEVICE").ok();
    #[cfg(feature = "cuda")]
    if let Some(w) = want.as_deref() {
        return burn::backend::cuda::CudaDevice { index: cuda_index(w).unwrap_or_else(|| bad_device(w)) };
    }
    #[cfg(all(feature = "tch", not(feature = "cuda")))]
    {
        use burn::backend::libtorch::LibTorchDevice;
        return match want.as_deref() {
            Some("cpu") => LibTorchDevice::Cpu,
            Some(w) => {
                let i = cuda_index(w).unwrap_or_else(|| bad_device(w));
                // Checked here: libtorch itself fails only at the first tensor, far from the cause.
                let n = tch::Cuda::device_count().max(0) as usize;
                if i >= n {
                    panic!(
                        "R2E_DEVICE={w:?}: libtorch sees {n} CUDA device(s) (none without a GPU or with a CPU-only torch)"
                    );
                }
                LibTorchDevice::Cuda(i)
            }
            None if tch::Cuda::is_available() => LibTorchDevice::Cuda(0),
            None => LibTorchDevice::Cpu,
        };
    }
    #[allow(unreachable_code)]
    {
        let _ = want;
        Default::default()
    }
}

/// `cuda` → 0, `cuda:N` → N.
#[cfg_attr(not(any(feature = "cuda", feature = "tch")), allow(dead_code))]
fn cuda_index(s: &str) -> Option<usize> {
    match s.strip_prefix("cuda") {
        Some("") => Some(0),
        Some(n) => n.strip_prefix(':').and_then(|n| n.parse().ok()),
        None => None,
    }
}

#[cfg(any(feature = "cuda", feature = "tch"))]
fn bad_device(w: &str) -> ! {
    panic!("R2E_DEVICE={w:?}: expected cpu (tch only), cuda or cuda:N")
}

/// `n` devices of backend `B` for data parallelism: GPUs 0..n on CUDA / WGPU / LibTorch-CUDA;
/// on CPU backends the one CPU device `n` times (the micro-batches then run in parallel threads
/// on it, which is how the equivalence with one device is tested here).
pub fn devices(n: usize) -> Vec<burn::tensor::Device<Train>> {
    let n = n.max(1);
    #[cfg(feature = "cuda")]
    return (0..n).map(|index| burn::backend::cuda::CudaDevice { index }).collect();
    #[cfg(all(feature = "tch", not(feature = "cuda")))]
    return if n == 1 {
        vec![device::<Train>()]
    } else {
        (0..n).map(burn::backend::libtorch::LibTorchDevice::Cuda).collect()
    };
    #[cfg(all(feature = "wgpu", not(any(feature = "cuda", feature = "tch"))))]
    return if n == 1 {
        vec![Default::default()]
    } else {
        (0..n).map(burn::backend::wgpu::WgpuDevice::DiscreteGpu).collect()
    };
    #[cfg(not(any(feature = "cuda", feature = "tch", feature = "wgpu")))]
    return vec![Default::default(); n];
}

/// Runs `f` on a worker thread of rayon's global pool (the pool the CPU kernels, Flex and the
/// gemm crate share) and returns its result; panics propagate. Called from an outside thread,
/// every parallel region wakes the pool's workers while the caller sleeps (two wake-ups and a
/// sleep per kernel call on 2 cores); from a worker, the caller runs its share of the region and
/// the other worker steals the rest. The workers get 64 MiB stacks, as the main thread would
/// need for deep module trees.
pub fn on_pool_worker<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    #[cfg(any(feature = "flex", feature = "tch"))]
    {
        // Fails only when the pool already exists (then its stacks are rayon's default).
        let _ = rayon::ThreadPoolBuilder::new().stack_size(64 << 20).build_global();
        let mut out = None;
        rayon::scope(|s| s.spawn(|_| out = Some(f())));
        out.expect("the scope ran its task")
    }
    #[cfg(not(any(feature = "flex", feature = "tch")))]
    f()
}

#[cfg(test)]
mod tests {
    #[test]
    fn r2e_device_names_parse() {
        assert_eq!(super::cuda_index("cuda"), Some(0));
        assert_eq!(super::cuda_index("cuda:3"), Some(3));
        for bad in ["cuda:", "cuda:x", "gpu", "cpu", "cuda3"] {
            assert_eq!(super::cuda_index(bad), None, "{bad}");
        }
    }

    /// tch builds that found the library serve malloc from tcmalloc; every other build (flex,
    /// tch without it) from the C library, unless tcmalloc was preloaded.
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn malloc_comes_from_tcmalloc_exactly_when_linked_or_preloaded() {
        let provider = super::malloc_provider().expect("dladdr names the object of malloc");
        let preloaded = std::env::var("LD_PRELOAD").is_ok_and(|v| v.contains("tcmalloc"));
        let want = super::TCMALLOC_LINKED.is_some() || preloaded;
        assert_eq!(super::tcmalloc_loaded(), want, "malloc from {provider}, linked {:?}", super::TCMALLOC_LINKED);
        if !want {
            assert!(provider.contains("libc.so"), "malloc from {provider}");
        }
    }

    /// `f` runs on a worker of the global pool, its kernels' parallel regions on the pool, and
    /// its result and panics come back.
    #[cfg(any(feature = "flex", feature = "tch"))]
    #[test]
    fn on_pool_worker_runs_on_a_worker() {
        use rayon::prelude::*;
        let (idx, sum) =
            super::on_pool_worker(|| (rayon::current_thread_index(), (0..1000u64).into_par_iter().sum::<u64>()));
        assert!(idx.is_some());
        assert_eq!(sum, 499_500);
        assert!(std::panic::catch_unwind(|| super::on_pool_worker(|| panic!("inside"))).is_err());
    }
}
