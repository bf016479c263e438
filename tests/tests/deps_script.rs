//! `scripts/deps.sh --dry-run` against fake system roots (`R2E_DEPS_ROOT`): the detection must
//! ask for exactly what the build lacks. A fresh Debian 12 has `libclang-cpp.so.14` (not a
//! libclang that bindgen loads) and no FFmpeg development files.

use std::path::Path;
use std::process::Command;

fn dry_run(root: &Path) -> Vec<String> {
    dry_run_with(root, &[])
}

fn dry_run_with(root: &Path, extra: &[&str]) -> Vec<String> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/deps.sh");
    let out = Command::new("bash")
        .arg(&script)
        .arg("--dry-run")
        .args(extra)
        .env("R2E_DEPS_ROOT", root)
        .output()
        .expect("bash runs");
    assert!(out.status.success(), "deps.sh --dry-run failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).split_whitespace().map(String::from).collect()
}

fn touch(root: &Path, rel: &str, body: &str) {
    let p = root.join(rel);
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    std::fs::write(p, body).unwrap();
}

const AV: [&str; 4] = ["libavcodec", "libavformat", "libavutil", "libswscale"];

#[test]
fn libclang_cpp_alone_is_not_libclang() {
    let root = tempfile::tempdir().unwrap();
    touch(root.path(), "usr/lib/x86_64-linux-gnu/libclang-cpp.so.14", "");
    touch(root.path(), "usr/lib/llvm-14/lib/libclang-cpp.so.1", "");
    let need = dry_run(root.path());
    assert!(need.contains(&"libclang-dev".to_string()), "{need:?}");
    for p in ["libavcodec-dev", "libavformat-dev", "libavutil-dev", "libswscale-dev", "pkg-config"] {
        assert!(need.contains(&p.to_string()), "{p} not asked for: {need:?}");
    }
}

#[test]
fn a_complete_root_needs_nothing_and_each_missing_piece_is_named() {
    if Command::new("pkg-config").arg("--version").output().is_err() {
        panic!("pkg-config is not installed: run scripts/deps.sh");
    }
    let root = tempfile::tempdir().unwrap();
    let r = root.path();
    touch(r, "usr/bin/pkg-config", "");
    touch(r, "usr/lib/x86_64-linux-gnu/libclang-cpp.so.14", "");
    for m in AV {
        touch(
            r,
            &format!("usr/lib/x86_64-linux-gnu/pkgconfig/{m}.pc"),
            &format!("Name: {m}\nDescription: fake\nVersion: 59.37.100\n"),
        );
    }
    // bindgen's runtime loading takes a suffix-versioned libclang; the headers are clang's own.
    touch(r, "usr/lib/llvm-14/lib/libclang.so.1", "");
    assert_eq!(dry_run(r), vec!["libclang-dev"], "libclang without clang's headers is not enough");
    touch(r, "usr/lib/llvm-14/lib/clang/14.0.6/include/stddef.h", "");
    assert!(dry_run(r).is_empty(), "{:?}", dry_run(r));
    std::fs::remove_file(r.join("usr/lib/x86_64-linux-gnu/pkgconfig/libswscale.pc")).unwrap();
    assert_eq!(dry_run(r), vec!["libavcodec-dev", "libavformat-dev", "libavutil-dev", "libswscale-dev"]);
    touch(
        r,
        "usr/lib/x86_64-linux-gnu/pkgconfig/libswscale.pc",
        "Name: libswscale\nDescription: fake\nVersion: 6.7.100\n",
    );
    std::fs::remove_file(r.join("usr/lib/llvm-14/lib/libclang.so.1")).unwrap();
    touch(r, "usr/lib/x86_64-linux-gnu/libclang-14.so.1", "");
    assert!(dry_run(r).is_empty(), "libclang-N.so.N is one of bindgen's names");
}

#[test]
fn vulkan_asks_for_lavapipe_and_the_loader_until_both_are_there() {
    let root = tempfile::tempdir().unwrap();
    let r = root.path();
    let vk = |r: &Path| -> Vec<String> {
        dry_run_with(r, &["--vulkan"]).into_iter().filter(|p| p.contains("vulkan")).collect()
    };
    assert_eq!(vk(r), vec!["mesa-vulkan-drivers", "libvulkan1"]);
    assert!(dry_run(r).iter().all(|p| !p.contains("vulkan")), "asked for Vulkan without --vulkan");
    touch(r, "usr/share/vulkan/icd.d/lvp_icd.x86_64.json", "{}");
    assert_eq!(vk(r), vec!["libvulkan1"]);
    touch(r, "usr/lib/x86_64-linux-gnu/libvulkan.so.1", "");
    assert!(vk(r).is_empty(), "{:?}", vk(r));
}

#[test]
fn tch_asks_for_tcmalloc_until_its_library_is_there() {
    let root = tempfile::tempdir().unwrap();
    let r = root.path();
    let tc = |r: &Path| -> Vec<String> {
        dry_run_with(r, &["--tch"]).into_iter().filter(|p| p.contains("tcmalloc")).collect()
    };
    assert_eq!(tc(r), vec!["libtcmalloc-minimal4"]);
    assert!(dry_run(r).iter().all(|p| !p.contains("tcmalloc")), "asked for tcmalloc without --tch");
    touch(r, "usr/lib/x86_64-linux-gnu/libtcmalloc_minimal.so.4", "");
    assert!(tc(r).is_empty(), "{:?}", tc(r));
}

#[test]
fn slurm_asks_for_slurm_wlm_and_munge_until_their_programs_are_there() {
    let tmp = tempfile::tempdir().unwrap();
    let r = tmp.path();
    let sl = |r: &Path| -> Vec<String> {
        dry_run_with(r, &["--slurm"]).into_iter().filter(|p| p.contains("slurm") || p == "munge").collect()
    };
    assert_eq!(sl(r), vec!["slurm-wlm", "munge"]);
    assert!(dry_run(r).iter().all(|p| !p.contains("slurm") && p != "munge"), "asked for Slurm without --slurm");
    for b in ["usr/sbin/slurmctld", "usr/sbin/slurmd", "usr/bin/sbatch"] {
        touch(r, b, "");
        std::fs::set_permissions(r.join(b), std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    }
    assert_eq!(sl(r), vec!["munge"]);
    touch(r, "usr/sbin/munged", "");
    std::fs::set_permissions(r.join("usr/sbin/munged"), std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    assert!(sl(r).is_empty());
}
