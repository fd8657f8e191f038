//! File helpers: atomic writes (temporary file in the same folder, then rename), so a failed run never
//! leaves a truncated output or destroys an existing file.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Writes `bytes` to `path` atomically: a sibling temporary file is written and synced, then renamed
/// over `path`. On any failure the temporary file is removed and `path` is untouched.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = temp_sibling(path);
    let result = (|| -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

/// Creates `dir` and its parents.
pub fn create_dir_all(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))
}

/// The temporary sibling `.NAME.PID.tmp` an atomic write of `path` goes through.
pub fn temp_sibling(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let tmp_name = format!(".{name}.{}.tmp", std::process::id());
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.join(tmp_name),
        _ => PathBuf::from(tmp_name),
    }
}

/// Checks that `path` is a regular file of at most `limit` bytes (from its metadata, before anything
/// is read) and returns its size. A FIFO or device would block or never end, a folder cannot be read.
pub fn check_input(path: &Path, limit: u64, what: &str) -> Result<u64> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        return Err(Error::format(
            path,
            format!("is not a regular file (a folder, FIFO or device); a {what} must be a file"),
        ));
    }
    if meta.len() > limit {
        return Err(Error::Limit {
            what: format!("{}: {what} file size", path.display()),
            limit: format!("{limit} bytes"),
            found: format!("{} bytes", meta.len()),
        });
    }
    Ok(meta.len())
}

/// Reads an input file whole after [`check_input`]; never more than `limit` bytes even if the file
/// grows while it is read.
pub fn read_input(path: &Path, limit: u64, what: &str) -> Result<Vec<u8>> {
    let len = check_input(path, limit, what)?;
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut bytes = Vec::with_capacity(len as usize);
    f.take(limit + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    if bytes.len() as u64 > limit {
        return Err(Error::Limit {
            what: format!("{}: {what} file size (grew while read)", path.display()),
            limit: format!("{limit} bytes"),
            found: format!("more than {limit} bytes"),
        });
    }
    Ok(bytes)
}

/// Removes the temporary files fidnet's own interrupted writes left in `dir` (`.NAME.PID.tmp` whose
/// process no longer runs). Returns how many were removed. Only where `/proc` tells which processes
/// run (Linux); elsewhere nothing is removed.
pub fn remove_stale_temps(dir: &Path) -> usize {
    if !Path::new("/proc/self").exists() {
        return 0;
    }
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = our_temp_pid(&name) else {
            continue;
        };
        let alive = Path::new("/proc").join(pid.to_string()).exists();
        if !alive
            && e.file_type().is_ok_and(|t| t.is_file())
            && std::fs::remove_file(e.path()).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

/// The PID in a name of the form [`temp_sibling`] makes, for the output kinds fidnet writes.
fn our_temp_pid(name: &str) -> Option<u32> {
    let rest = name.strip_prefix('.')?.strip_suffix(".tmp")?;
    let (stem, pid) = rest.rsplit_once('.')?;
    let ours = [".label", ".png", ".ply", ".npy", ".json", ".mcap"];
    if !ours.iter().any(|ext| stem.ends_with(ext)) {
        return None;
    }
    pid.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temp_names_are_recognised() {
        assert_eq!(our_temp_pid(".000000.label.1234.tmp"), Some(1234));
        assert_eq!(our_temp_pid(".a.b_bev.png.7.tmp"), Some(7));
        assert_eq!(our_temp_pid(".notes.txt.7.tmp"), None);
        assert_eq!(our_temp_pid("000000.label.7.tmp"), None);
        assert_eq!(our_temp_pid(".x.label.abc.tmp"), None);
    }
}
