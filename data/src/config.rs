//! Experiment configs: TOML files where `extends = "base.toml"` (relative to the including file)
//! pulls in a parent that the child deep-merges over, `--set key=value` overrides (the value is
//! TOML, falling back to a bare string), unknown keys are rejected with the file and dotted key
//! named, and the resolved config is written into each run folder.

use serde::de::DeserializeOwned;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use toml::{Table, Value};

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: invalid TOML: {msg}", path.display())]
    Parse { path: PathBuf, msg: String },
    #[error("{}: `extends` must be a string path", path.display())]
    BadExtends { path: PathBuf },
    #[error("{}: `extends` cycle through {}", path.display(), again.display())]
    Cycle { path: PathBuf, again: PathBuf },
    #[error("--set `{0}`: expected key=value")]
    BadSet(String),
    #[error("{origin}: key `{key}`: {msg}")]
    Invalid { origin: String, key: String, msg: String },
}

/// A merged config tree with the file (or `--set`) each leaf came from.
#[derive(Clone, Debug)]
pub struct Loaded {
    pub value: Table,
    pub origins: BTreeMap<String, String>,
    /// Files read, the requested one first, then its ancestors.
    pub files: Vec<PathBuf>,
}

fn leaves(prefix: &str, t: &Table, out: &mut Vec<String>) {
    for (k, v) in t {
        let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
        match v {
            Value::Table(sub) => leaves(&key, sub, out),
            _ => out.push(key),
        }
    }
}

/// Deep-merge `over` into `base` (tables merge, everything else replaces).
pub fn merge(base: &mut Table, over: Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(Value::Table(b)), Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

fn load_file(path: &Path, stack: &mut Vec<PathBuf>) -> Result<Loaded, ConfigError> {
    let canon = path.canonicalize().map_err(|e| ConfigError::Io { path: path.into(), source: e })?;
    if stack.contains(&canon) {
        return Err(ConfigError::Cycle { path: stack.last().cloned().unwrap_or_default(), again: path.into() });
    }
    stack.push(canon);
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io { path: path.into(), source: e })?;
    let mut t: Table =
        toml::from_str(&text).map_err(|e| ConfigError::Parse { path: path.into(), msg: e.to_string() })?;
    let mut out = match t.remove("extends") {
        None => Loaded { value: Table::new(), origins: BTreeMap::new(), files: vec![] },
        Some(Value::String(parent)) => {
            let p = path.parent().unwrap_or(Path::new(".")).join(parent);
            load_file(&p, stack)?
        }
        Some(_) => return Err(ConfigError::BadExtends { path: path.into() }),
    };
    let mut keys = vec![];
    leaves("", &t, &mut keys);
    for k in keys {
        out.origins.insert(k, path.display().to_string());
    }
    merge(&mut out.value, t);
    out.files.insert(0, path.into());
    stack.pop();
    Ok(out)
}

/// A resolved config from its text (no `extends`; `path` names it in errors): a run folder's
/// `config.resolved.toml`, or one compiled into a binary.
pub fn load_str(text: &str, path: &Path) -> Result<Loaded, ConfigError> {
    let t: Table = toml::from_str(text).map_err(|e| ConfigError::Parse { path: path.into(), msg: e.to_string() })?;
    if t.contains_key("extends") {
        return Err(ConfigError::Parse { path: path.into(), msg: "a resolved config has no `extends`".into() });
    }
    let mut keys = vec![];
    leaves("", &t, &mut keys);
    let origins = keys.into_iter().map(|k| (k, path.display().to_string())).collect();
    Ok(Loaded { value: t, origins, files: vec![path.into()] })
}

/// Parse `--set` values: TOML literals (`1e-4`, `true`, `[1, 2]`, `"x"`), else a bare string.
fn parse_value(s: &str) -> Value {
    toml::from_str::<Table>(&format!("v = {s}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| Value::String(s.to_string()))
}

/// Load `path` with its `extends` chain, then apply `sets` (`a.b.c=value`).
pub fn load(path: &Path, sets: &[String]) -> Result<Loaded, ConfigError> {
    let mut l = load_file(path, &mut vec![])?;
    for s in sets {
        let (k, v) = s.split_once('=').ok_or_else(|| ConfigError::BadSet(s.clone()))?;
        let k = k.trim();
        let parts: Vec<&str> = k.split('.').collect();
        let mut node = &mut l.value;
        for p in &parts[..parts.len() - 1] {
            let e = node.entry(p.to_string()).or_insert_with(|| Value::Table(Table::new()));
            node = match e {
                Value::Table(t) => t,
                _ => {
                    return Err(ConfigError::Invalid {
                        origin: "--set".into(),
                        key: k.into(),
                        msg: format!("`{p}` is not a table"),
                    });
                }
            };
        }
        node.insert(parts[parts.len() - 1].to_string(), parse_value(v.trim()));
        l.origins.insert(k.to_string(), "--set".into());
    }
    Ok(l)
}

impl Loaded {
    /// Where `key` (or its closest parent) was set.
    pub fn origin_of(&self, key: &str) -> String {
        let mut k = key.to_string();
        loop {
            if let Some(o) = self.origins.get(&k) {
                return o.clone();
            }
            if let Some(o) =
                self.origins.iter().find(|(ok, _)| ok.starts_with(&format!("{k}."))).map(|(_, o)| o.clone())
            {
                return o;
            }
            match k.rfind('.') {
                Some(i) => k.truncate(i),
                None => return self.files.first().map(|f| f.display().to_string()).unwrap_or_default(),
            }
        }
    }

    /// Deserialize into a typed config whose structs use `#[serde(deny_unknown_fields)]`.
    pub fn parse<T: DeserializeOwned>(&self) -> Result<T, ConfigError> {
        serde_path_to_error::deserialize(Value::Table(self.value.clone())).map_err(|e| {
            let path = e.path().to_string();
            let msg = e.inner().to_string();
            // serde names the unknown field in the message, not in the path.
            let key = match msg.split('`').nth(1) {
                Some(field) if msg.starts_with("unknown field") => {
                    if path == "." || path.is_empty() {
                        field.to_string()
                    } else {
                        format!("{path}.{field}")
                    }
                }
                _ => path,
            };
            ConfigError::Invalid { origin: self.origin_of(&key), key, msg }
        })
    }

    /// The resolved TOML, with a header naming the source files and the git revision.
    pub fn resolved(&self) -> String {
        let files: Vec<String> = self.files.iter().map(|f| f.display().to_string()).collect();
        format!(
            "# resolved from: {}\n# git revision: {}\n{}",
            files.join(" <- "),
            git_revision(),
            toml::to_string_pretty(&self.value).unwrap_or_default()
        )
    }

    /// Write `config.resolved.toml` into `run_dir` atomically.
    pub fn write_resolved(&self, run_dir: &Path) -> Result<PathBuf, ConfigError> {
        let p = run_dir.join("config.resolved.toml");
        crate::atomic::write_bytes(&p, self.resolved().as_bytes())
            .map_err(|e| ConfigError::Io { path: p.clone(), source: std::io::Error::other(e.to_string()) })?;
        Ok(p)
    }
}

/// `git rev-parse HEAD` of the working directory, or "unknown".
pub fn git_revision() -> String {
    std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Deserialize, Debug)]
    #[serde(deny_unknown_fields)]
    struct Cfg {
        run: Run,
        loss: Loss,
    }
    #[derive(Deserialize, Debug)]
    #[serde(deny_unknown_fields)]
    struct Run {
        name: String,
        seed: u64,
    }
    #[derive(Deserialize, Debug)]
    #[serde(deny_unknown_fields)]
    struct Loss {
        camera: f64,
        depth: f64,
    }

    #[test]
    fn extends_merges_set_overrides_and_unknown_keys_name_file_and_key() {
        let d = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(d.path().join("abl")).unwrap();
        std::fs::write(
            d.path().join("base.toml"),
            "[run]\nname = \"base\"\nseed = 1\n[loss]\ncamera = 10.0\ndepth = 1.0\n",
        )
        .unwrap();
        std::fs::write(
            d.path().join("abl/no_cam.toml"),
            "extends = \"../base.toml\"\nrun.name = \"no_cam\"\nloss.camera = 0.0\n",
        )
        .unwrap();
        let l = load(&d.path().join("abl/no_cam.toml"), &["run.seed=7".into()]).unwrap();
        let c: Cfg = l.parse().unwrap();
        assert_eq!((c.run.name.as_str(), c.run.seed, c.loss.camera, c.loss.depth), ("no_cam", 7, 0.0, 1.0));
        assert_eq!(l.files.len(), 2);
        assert!(l.origin_of("loss.depth").ends_with("base.toml"));
        assert_eq!(l.origin_of("run.seed"), "--set");

        std::fs::write(d.path().join("abl/typo.toml"), "extends = \"../base.toml\"\nloss.cmaera = 5.0\n").unwrap();
        let e = load(&d.path().join("abl/typo.toml"), &[]).unwrap().parse::<Cfg>().unwrap_err().to_string();
        assert!(e.contains("typo.toml") && e.contains("loss.cmaera"), "{e}");
        let e = load(&d.path().join("abl/no_cam.toml"), &["loss.dpeth=2".into()])
            .unwrap()
            .parse::<Cfg>()
            .unwrap_err()
            .to_string();
        assert!(e.contains("--set") && e.contains("loss.dpeth"), "{e}");
        let e = load(&d.path().join("abl/no_cam.toml"), &["loss.depth=\"x\"".into()])
            .unwrap()
            .parse::<Cfg>()
            .unwrap_err()
            .to_string();
        assert!(e.contains("loss.depth"), "{e}");

        std::fs::write(d.path().join("a.toml"), "extends = \"b.toml\"\n").unwrap();
        std::fs::write(d.path().join("b.toml"), "extends = \"a.toml\"\n").unwrap();
        assert!(matches!(load(&d.path().join("a.toml"), &[]), Err(ConfigError::Cycle { .. })));

        let run = d.path().join("run");
        let p = l.write_resolved(&run).unwrap();
        let back: Table = toml::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
        assert_eq!(back, l.value, "the resolved file reloads to the same tree");
    }
}
