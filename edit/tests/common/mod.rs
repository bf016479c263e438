//! Checks shared by the command-line tests.

use std::path::Path;

/// What the authors' scripts see in an output folder: no `.staging` (or other hidden) entry,
/// and, when `numbered`, every sub-folder sortable by its trailing `_NNNN` as their
/// video-generation script sorts the edited demos (`int(name.split("_")[-1])`).
pub fn assert_clean_output(dir: &Path, numbered: bool) {
    assert!(!dir.join(".staging").exists(), "{}/.staging left after the run", dir.display());
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        assert!(!name.starts_with('.'), "{}: hidden entry {name} left after the run", dir.display());
        if numbered && e.path().is_dir() {
            let tail = name.rsplit('_').next().unwrap();
            assert!(
                tail.parse::<i64>().is_ok(),
                "{}: sub-folder {name} breaks the authors' int(name.split('_')[-1]) sort",
                dir.display()
            );
        }
    }
}
