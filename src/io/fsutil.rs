//! File helpers: atomic writes (temporary file in the same folder, then rename), so a failed run never
//! leaves a truncated output or destroys an existing file; [`Staging`], which holds every output of a
//! run in temporary files until the run has succeeded; and the removal of the temporary files an
//! interrupted run left, which only ever touches files fidnet's own naming scheme and owner could
//! have made, never an input of the run.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Error, Result};

/// The marker every temporary file name of fidnet carries: `.NAME.fidnet-PID-SERIAL.tmp`.
const TEMP_MARKER: &str = "fidnet-";

/// Writes `bytes` to `path` atomically: a sibling temporary file is written and synced, then renamed
/// over `path`. On any failure the temporary file is removed and `path` is untouched.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let (mut f, tmp) = create_temp(path)?;
    let result = f.write_all(bytes).and_then(|_| f.sync_all());
    drop(f);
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

/// A fresh temporary sibling `.NAME.fidnet-PID-SERIAL.tmp` of `path`: the serial is unique in the
/// process, so two writers of one run never share a temporary file.
pub fn temp_sibling(path: &Path) -> PathBuf {
    static SERIAL: AtomicU64 = AtomicU64::new(0);
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let serial = SERIAL.fetch_add(1, Ordering::Relaxed);
    let tmp_name = format!(".{name}.{TEMP_MARKER}{}-{serial}.tmp", std::process::id());
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.join(tmp_name),
        _ => PathBuf::from(tmp_name),
    }
}

/// Creates a new temporary sibling of `path` (never an existing file: `create_new`).
pub fn create_temp(path: &Path) -> Result<(std::fs::File, PathBuf)> {
    let tmp = temp_sibling(path);
    let f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&tmp)
        .map_err(|e| Error::io(&tmp, e))?;
    Ok((f, tmp))
}

/// The outputs of one run, held in temporary files beside their destinations until
/// [`Staging::commit`] renames them into place. Dropped without a commit (the run failed), it removes
/// every temporary file, so a failed run leaves none of its outputs behind.
#[derive(Debug, Default)]
pub struct Staging {
    /// (temporary file, destination), in staging order.
    files: Vec<(PathBuf, PathBuf)>,
}

impl Staging {
    /// Nothing staged.
    pub fn new() -> Staging {
        Staging::default()
    }

    /// A temporary path for the output `dest` (its folder is created); whatever is written there is
    /// renamed to `dest` by [`Staging::commit`].
    pub fn path(&mut self, dest: &Path) -> Result<PathBuf> {
        if let Some(parent) = dest.parent().filter(|p| !p.as_os_str().is_empty()) {
            create_dir_all(parent)?;
        }
        let tmp = temp_sibling(dest);
        self.files.push((tmp.clone(), dest.to_path_buf()));
        Ok(tmp)
    }

    /// Stages `bytes` as the output `dest`.
    pub fn write(&mut self, dest: &Path, bytes: &[u8]) -> Result<()> {
        let tmp = self.path(dest)?;
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .map_err(|e| Error::io(&tmp, e))?;
        f.write_all(bytes)
            .and_then(|_| f.sync_all())
            .map_err(|e| Error::io(dest, e))
    }

    /// Outputs staged so far.
    pub fn len(&self) -> usize {
        self.files.len()
    }

    /// Whether nothing is staged.
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }

    /// Renames every staged file into place, in staging order. A destination that is a folder is
    /// refused before anything is renamed; should a rename still fail, the files not yet renamed are
    /// removed, so are the ones renamed to paths that held nothing before, and the error says how
    /// many outputs had replaced an existing file.
    pub fn commit(mut self) -> Result<()> {
        let files = std::mem::take(&mut self.files);
        let remove_all = |files: &[(PathBuf, PathBuf)]| {
            for (t, _) in files {
                let _ = std::fs::remove_file(t);
            }
        };
        if let Some((_, dest)) = files.iter().find(|(_, d)| d.is_dir()) {
            remove_all(&files);
            return Err(Error::format(
                dest,
                "is a folder; an output file of the run was to be written there (nothing was written)",
            ));
        }
        let mut new_paths = vec![];
        for (done, (tmp, dest)) in files.iter().enumerate() {
            let existed = std::fs::symlink_metadata(dest).is_ok();
            if let Err(e) = std::fs::rename(tmp, dest) {
                remove_all(&files[done..]);
                for p in &new_paths {
                    let _ = std::fs::remove_file(p);
                }
                let replaced = done - new_paths.len();
                return Err(Error::Io {
                    path: dest.clone(),
                    source: std::io::Error::new(
                        e.kind(),
                        format!("{e} (committing the run's outputs: {replaced} existing file(s) had already been replaced, the others were not written)"),
                    ),
                });
            }
            if !existed {
                new_paths.push(dest.clone());
            }
        }
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        for (tmp, _) in &self.files {
            let _ = std::fs::remove_file(tmp);
        }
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

/// Removes the temporary files fidnet's own interrupted writes left in `dir` and returns how many.
/// A file is removed only when all of these hold: its name is one [`temp_sibling`] makes for an
/// output kind fidnet writes (`.NAME.fidnet-PID-SERIAL.tmp`), the process PID no longer runs, it is a
/// regular file (not a link) with one name (a hard link of something else has two) owned by this
/// process's user, and it is none of `inputs` (compared by resolved path and by device and inode).
/// Only where `/proc` tells which processes run (Linux); elsewhere nothing is removed.
pub fn remove_stale_temps(dir: &Path, inputs: &[PathBuf]) -> usize {
    if !Path::new("/proc/self").exists() {
        return 0;
    }
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let named: Vec<(&str, PathBuf)> = inputs.iter().map(|p| ("input", p.clone())).collect();
    let protected = Protected::new(&named);
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = our_temp_pid(&name) else {
            continue;
        };
        let path = e.path();
        let alive = Path::new("/proc").join(pid.to_string()).exists();
        if !alive
            && made_by_us(&path)
            && protected.check(&path).is_ok()
            && std::fs::remove_file(&path).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

/// Whether `path` is a regular file (not followed through a link) with a single name, owned by the
/// effective user of this process: what an interrupted write of ours leaves.
#[cfg(unix)]
fn made_by_us(path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    let Ok(m) = std::fs::symlink_metadata(path) else {
        return false;
    };
    // SAFETY: geteuid has no preconditions and cannot fail.
    let uid = unsafe { libc_geteuid() };
    m.file_type().is_file() && m.nlink() == 1 && m.uid() == uid
}

#[cfg(not(unix))]
fn made_by_us(_: &Path) -> bool {
    false
}

#[cfg(unix)]
extern "C" {
    #[link_name = "geteuid"]
    fn libc_geteuid() -> u32;
}

/// The PID in a name of the form [`temp_sibling`] makes, for the output kinds fidnet writes.
fn our_temp_pid(name: &str) -> Option<u32> {
    let rest = name.strip_prefix('.')?.strip_suffix(".tmp")?;
    let (stem, tag) = rest.rsplit_once('.')?;
    let (pid, serial) = tag.strip_prefix(TEMP_MARKER)?.split_once('-')?;
    serial.parse::<u64>().ok()?;
    let ours = [
        ".label",
        ".png",
        ".ply",
        ".npy",
        ".json",
        ".mcap",
        ".tsv",
        ".safetensors",
        ".csv",
    ];
    if !ours.iter().any(|ext| stem.ends_with(ext)) {
        return None;
    }
    pid.parse().ok()
}

/// Input files no output may replace, compared by resolved path and, on Unix, by device and inode
/// (which also catches hard links).
#[derive(Debug)]
pub struct Protected {
    files: Vec<ProtectedFile>,
}

/// What an input is, the input as named, its resolved path, and its (device, inode) when it exists.
type ProtectedFile = (String, PathBuf, PathBuf, Option<(u64, u64)>);

impl Protected {
    /// Protects `inputs`, each with what it is (paths that do not exist protect nothing).
    pub fn new(inputs: &[(&str, PathBuf)]) -> Protected {
        let files = inputs
            .iter()
            .map(|(kind, p)| (kind.to_string(), p.clone(), resolve(p), file_id(p)))
            .collect();
        Protected { files }
    }

    /// Refuses `output` when it is one of the inputs.
    pub fn check(&self, output: &Path) -> Result<()> {
        let r = resolve(output);
        let id = file_id(output);
        for (kind, input, resolved, input_id) in &self.files {
            if *resolved == r || (id.is_some() && id == *input_id) {
                return Err(Error::OutputIsInput {
                    output: output.to_path_buf(),
                    kind: kind.clone(),
                    input: input.clone(),
                });
            }
        }
        Ok(())
    }
}

/// The path with links followed: the file itself when it exists, else its folder's real path joined
/// with its name, else the absolute path.
pub fn resolve(p: &Path) -> PathBuf {
    if let Ok(c) = std::fs::canonicalize(p) {
        return c;
    }
    if let (Some(parent), Some(name)) = (p.parent(), p.file_name()) {
        let parent = if parent.as_os_str().is_empty() {
            Path::new(".")
        } else {
            parent
        };
        if let Ok(c) = std::fs::canonicalize(parent) {
            return c.join(name);
        }
    }
    std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf())
}

#[cfg(unix)]
pub(crate) fn file_id(p: &Path) -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata(p).ok().map(|m| (m.dev(), m.ino()))
}

#[cfg(not(unix))]
pub(crate) fn file_id(_: &Path) -> Option<(u64, u64)> {
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temp_names_are_recognised() {
        assert_eq!(our_temp_pid(".000000.label.fidnet-1234-0.tmp"), Some(1234));
        assert_eq!(our_temp_pid(".a.b_bev.png.fidnet-7-12.tmp"), Some(7));
        assert_eq!(our_temp_pid(".notes.txt.fidnet-7-0.tmp"), None);
        assert_eq!(our_temp_pid("000000.label.fidnet-7-0.tmp"), None);
        assert_eq!(our_temp_pid(".x.label.fidnet-abc-0.tmp"), None);
        // The scheme before the marker (a user's file may look like it) is not ours.
        assert_eq!(our_temp_pid(".000000.label.1234.tmp"), None);
    }

    #[test]
    fn temp_siblings_are_unique_and_recognised() {
        let a = temp_sibling(Path::new("d/x.label"));
        let b = temp_sibling(Path::new("d/x.label"));
        assert_ne!(a, b);
        let name = a.file_name().unwrap().to_string_lossy().into_owned();
        assert_eq!(our_temp_pid(&name), Some(std::process::id()));
    }
}
