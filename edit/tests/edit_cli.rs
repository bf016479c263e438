//! `infer edit` from the command line: the timing table, the summary file, resume, and the
//! refusal to resume into a folder written with another config.

use std::process::Command;

mod common;

#[test]
fn edit_cli_prints_the_profile_resumes_and_refuses_a_changed_config() {
    let tmp = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_infer");
    let root = tmp.path().join("synth");
    let run = |args: &[&str]| Command::new(bin).args(args).output().unwrap();
    let o = run(&[
        "synth",
        "--frames",
        "90",
        "--width",
        "160",
        "--height",
        "120",
        "--seed",
        "5",
        "--out",
        root.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/edit/synth_world.toml");
    let out = tmp.path().join("edit");
    let edit = |extra: &[&str]| {
        let mut a = vec![
            "edit",
            "--config",
            cfg,
            "--root",
            root.to_str().unwrap(),
            "--task",
            "9001",
            "--out",
            out.to_str().unwrap(),
            "--demos",
            "1",
            "--eval-every",
            "10",
            "--set",
            "options.previews=false",
        ];
        a.extend_from_slice(extra);
        run(&a)
    };
    let o = edit(&[]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        stdout.contains("| compose frames |") && stdout.contains("frames/s") && stdout.contains("demos: 1 (1 new"),
        "{stdout}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("edit_summary.json")).unwrap()).unwrap();
    assert!(summary["demos"][0]["eval"]["arm"]["mae_m"].as_f64().unwrap() < 2e-3);
    assert!(stdout.contains("size per demo:"), "{stdout}");
    common::assert_clean_output(&out, true);
    common::assert_clean_output(&root, false);
    let o = edit(&[]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("0 new, 1 kept"), "{}", String::from_utf8_lossy(&o.stdout));
    let o = edit(&["--set", "options.fill=\"released\""]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("config.resolved.toml"), "{err}");
    common::assert_clean_output(&out, true);
}
