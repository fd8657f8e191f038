//! A tune cache file: one measured choice per line, `device key \t shape key \t choice \t ms`,
//! for whichever executor measured it (the GPU tuner keys lines by adapter, the CPU tuner by CPU
//! model and vector path). The file keeps every line it read, so one executor's save never drops
//! another's lines, nor those a newer fidnet wrote with choices this build does not know.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// One line: which device, which shape, what was chosen and its time.
#[derive(Clone, Debug, PartialEq)]
pub struct TuneLine {
    /// The device's key (adapter, driver, kernel set; or CPU model and path).
    pub device: String,
    /// The shape's key.
    pub shape: String,
    /// The choice's name, as its executor writes it.
    pub choice: String,
    /// Its measured time, milliseconds.
    pub ms: f64,
}

/// The lines of one cache file, in file order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TuneFile {
    /// Every line read or added.
    pub lines: Vec<TuneLine>,
}

/// `$XDG_CACHE_HOME/fidnet/NAME`, else `$HOME/.cache/fidnet/NAME`.
pub fn cache_path(name: &str) -> Option<PathBuf> {
    let base = std::env::var_os("XDG_CACHE_HOME")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))?;
    Some(base.join("fidnet").join(name))
}

impl TuneFile {
    /// Reads `path`; a missing file is an empty cache, a damaged one an error naming the line.
    pub fn load(path: &Path) -> Result<TuneFile> {
        match std::fs::metadata(path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(TuneFile::default()),
            _ => {}
        }
        // Bounded and regular-file only: a cache path may name anything (a FIFO, /dev/zero).
        let bytes =
            crate::io::fsutil::read_input(path, crate::limits::MAX_TUNE_CACHE_BYTES, "tune cache")?;
        let text = String::from_utf8(bytes).map_err(|_| Error::format(path, "not UTF-8 text"))?;
        let mut lines = vec![];
        for (n, line) in text.lines().enumerate() {
            if line.trim().is_empty() || line.starts_with('#') {
                continue;
            }
            let bad = |msg: &str| Error::format(path, format!("line {}: {msg}", n + 1));
            let f: Vec<&str> = line.split('\t').collect();
            let [device, shape, choice, ms] = f[..] else {
                return Err(bad("expected 4 tab-separated fields"));
            };
            let ms: f64 = ms.parse().map_err(|_| bad("bad milliseconds"))?;
            lines.push(TuneLine {
                device: device.into(),
                shape: shape.into(),
                choice: choice.into(),
                ms,
            });
        }
        Ok(TuneFile { lines })
    }

    /// `device`'s lines as `(shape, choice)`.
    pub fn choices<'a>(&'a self, device: &'a str) -> impl Iterator<Item = (&'a str, &'a str)> {
        self.lines
            .iter()
            .filter(move |l| l.device == device)
            .map(|l| (l.shape.as_str(), l.choice.as_str()))
    }

    /// Sets `device`'s choice for `shape` (replacing the one stored).
    pub fn set(&mut self, device: &str, shape: &str, choice: &str, ms: f64) {
        self.lines
            .retain(|l| !(l.device == device && l.shape == shape));
        self.lines.push(TuneLine {
            device: device.into(),
            shape: shape.into(),
            choice: choice.into(),
            ms,
        });
    }

    /// Writes the file to `path` (atomically, creating its directory) under a `# header` line.
    pub fn save(&self, path: &Path, header: &str) -> Result<()> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        }
        let mut text = format!("# {header}\n");
        for l in &self.lines {
            let clean = |s: &str| s.replace(['\t', '\n'], " ");
            text.push_str(&format!(
                "{}\t{}\t{}\t{:.3}\n",
                clean(&l.device),
                clean(&l.shape),
                clean(&l.choice),
                l.ms
            ));
        }
        crate::io::fsutil::write_atomic(path, text.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_round_trip_and_foreign_lines_survive_a_save() {
        let dir = std::env::temp_dir().join(format!("fidnet-tune-file-{}", std::process::id()));
        let path = dir.join("tune.tsv");
        let mut f = TuneFile::default();
        f.set("gpu A", "k3s1 1>2 4x4", "direct", 1.5);
        f.set("cpu B", "k3s1 1>2 4x4", "f4x48", 2.0);
        f.set("cpu B", "k3s1 1>2 4x4", "f6x24", 1.0);
        f.save(&path, "test").unwrap();
        let back = TuneFile::load(&path).unwrap();
        assert_eq!(back.lines.len(), 2);
        assert_eq!(
            back.choices("cpu B").collect::<Vec<_>>(),
            [("k3s1 1>2 4x4", "f6x24")]
        );
        assert_eq!(back.choices("gpu A").count(), 1);
        std::fs::write(&path, "a\tb\tc\n").unwrap();
        let e = TuneFile::load(&path).unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("tune.tsv"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
