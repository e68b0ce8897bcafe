//! A run's results, written so that they are never lost or mixed.
//!
//! Every file goes into a staging directory next to the target (`.<name>.partial-<pid>-<n>`),
//! and the staging directory becomes `<DIR>` in one rename when the run has written
//! everything. A directory that holds an earlier run (only the files a run writes) is
//! exchanged with the new one atomically (Linux `renameat2(RENAME_EXCHANGE)`), so a reader of
//! `<DIR>` sees the old run or the new one, never a mix: also with two runs on the same
//! `<DIR>` at once, and when a run is killed while writing (then `<DIR>` is untouched and the
//! staging directory, named `partial`, is what is left). A directory that holds anything
//! else is refused before the run starts.
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// The files a tracking run writes; a directory holding only these is a run to replace.
pub const RUN_FILES: &[&str] = &[
    "track.csv",
    "summary.json",
    "positions.png",
    "error.png",
    "torques.png",
    "step_times.png",
    "estimate.png",
    "velocities.png",
    "scenario.toml",
    "replay.html",
];

/// Writes `path` whole or not at all: `write` fills a hidden file beside it (its name ends in
/// `.tmp`), which is then renamed to `path`; on failure it is removed and `path` is left as it
/// was.
pub fn write_whole<E: From<std::io::Error>>(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), E> {
    let staging = path.with_file_name(format!(
        ".{}.{}.tmp",
        path.file_name().unwrap_or_default().to_string_lossy(),
        std::process::id()
    ));
    let outcome = write(&staging).and_then(|()| Ok(std::fs::rename(&staging, path)?));
    if outcome.is_err() {
        let _ = std::fs::remove_file(&staging);
    }
    outcome
}

/// Errors of preparing or committing a run directory.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum OutputError {
    #[error("--out {}: is a file, not a directory: give a directory (it is created)", .0.display())]
    NotADirectory(PathBuf),
    #[error(
        "--out {}: holds `{entry}`, which is not a file of a run: give a new or empty directory, \
         or one that holds an earlier run (it is replaced)",
        .dir.display()
    )]
    ForeignContent { dir: PathBuf, entry: String },
    #[error("--out {}: {what}: {source}", .path.display())]
    Io {
        path: PathBuf,
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
}

fn io<'a>(path: &'a Path, what: &'static str) -> impl FnOnce(std::io::Error) -> OutputError + 'a {
    move |source| OutputError::Io {
        path: path.to_path_buf(),
        what,
        source,
    }
}

/// The staging directory of one run and the directory it becomes.
#[derive(Debug)]
pub struct RunDirectory {
    target: PathBuf,
    staging: PathBuf,
    committed: bool,
}

impl RunDirectory {
    /// Checks `target` (a new directory, an empty one, or an earlier run's) and creates the
    /// staging directory beside it, so that an unusable `--out` fails before the run.
    pub fn prepare(target: &Path) -> Result<Self, OutputError> {
        check_target(target)?;
        let name = target
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .ok_or_else(|| OutputError::Io {
                path: target.to_path_buf(),
                what: "has no directory name",
                source: std::io::Error::from(std::io::ErrorKind::InvalidInput),
            })?;
        let parent = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent).map_err(io(&parent, "creating the parent directory"))?;
        static COUNT: AtomicUsize = AtomicUsize::new(0);
        loop {
            let n = COUNT.fetch_add(1, Ordering::Relaxed);
            let staging = parent.join(format!(".{name}.partial-{}-{n}", std::process::id()));
            match std::fs::create_dir(&staging) {
                Ok(()) => {
                    return Ok(Self {
                        target: target.to_path_buf(),
                        staging,
                        committed: false,
                    })
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(io(&parent, "creating a directory beside it")(e)),
            }
        }
    }

    /// Where the run's file `name` is written before the commit.
    pub fn file(&self, name: &str) -> PathBuf {
        self.staging.join(name)
    }

    /// The directory the run becomes.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Makes the staging directory the target: renamed into place, or exchanged atomically
    /// with the earlier run there (which is then removed).
    pub fn commit(mut self) -> Result<(), OutputError> {
        // Another run may create or replace the target meanwhile: each attempt either puts
        // ours in place whole or finds the target changed and tries again.
        for _ in 0..16 {
            match std::fs::symlink_metadata(&self.target) {
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                    match std::fs::rename(&self.staging, &self.target) {
                        Ok(()) => {
                            self.committed = true;
                            return Ok(());
                        }
                        Err(e) if target_appeared(&e) => continue,
                        Err(e) => return Err(io(&self.target, "moving the results into place")(e)),
                    }
                }
                Err(e) => return Err(io(&self.target, "reading")(e)),
                Ok(_) => {
                    check_target(&self.target)?;
                    match exchange(&self.staging, &self.target) {
                        Ok(()) => {
                            self.committed = true;
                            // The staging path now holds the earlier run.
                            let _ = std::fs::remove_dir_all(&self.staging);
                            return Ok(());
                        }
                        Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
                        Err(e) => {
                            return Err(io(&self.target, "replacing the earlier run")(e));
                        }
                    }
                }
            }
        }
        Err(OutputError::Io {
            path: self.target.clone(),
            what: "kept changing while the results were moved into place",
            source: std::io::Error::from(std::io::ErrorKind::WouldBlock),
        })
    }
}

impl Drop for RunDirectory {
    fn drop(&mut self) {
        // A run that is not committed leaves nothing behind.
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.staging);
        }
    }
}

fn target_appeared(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::AlreadyExists | std::io::ErrorKind::DirectoryNotEmpty
    )
}

/// A target that does not exist, is empty, or holds only [`RUN_FILES`].
fn check_target(target: &Path) -> Result<(), OutputError> {
    let meta = match std::fs::symlink_metadata(target) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io(target, "reading")(e)),
        Ok(meta) => meta,
    };
    if !meta.is_dir() {
        return Err(OutputError::NotADirectory(target.to_path_buf()));
    }
    let entries = std::fs::read_dir(target).map_err(io(target, "listing"))?;
    for entry in entries {
        let entry = entry.map_err(io(target, "listing"))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let is_file = entry.file_type().map(|t| t.is_file()).unwrap_or(false);
        if !(is_file && RUN_FILES.contains(&name.as_str())) {
            return Err(OutputError::ForeignContent {
                dir: target.to_path_buf(),
                entry: name,
            });
        }
    }
    Ok(())
}

/// Swaps two directories in one step.
#[cfg(target_os = "linux")]
fn exchange(a: &Path, b: &Path) -> std::io::Result<()> {
    use std::ffi::CString;
    use std::os::unix::ffi::OsStrExt;
    let c = |p: &Path| {
        CString::new(p.as_os_str().as_bytes())
            .map_err(|_| std::io::Error::from(std::io::ErrorKind::InvalidInput))
    };
    let (a_c, b_c) = (c(a)?, c(b)?);
    // SAFETY: both are NUL-terminated paths that live through the call.
    let status = unsafe {
        libc::renameat2(
            libc::AT_FDCWD,
            a_c.as_ptr(),
            libc::AT_FDCWD,
            b_c.as_ptr(),
            libc::RENAME_EXCHANGE,
        )
    };
    if status == 0 {
        return Ok(());
    }
    let error = std::io::Error::last_os_error();
    match error.raw_os_error() {
        // File systems without the exchange: the two renames below.
        Some(libc::EINVAL) | Some(libc::ENOSYS) => exchange_by_renames(a, b),
        _ => Err(error),
    }
}

#[cfg(not(target_os = "linux"))]
fn exchange(a: &Path, b: &Path) -> std::io::Result<()> {
    exchange_by_renames(a, b)
}

/// `b` moves aside, `a` takes its place, and the old `b` ends at `a`: for a moment `b` is
/// missing, but never mixed.
fn exchange_by_renames(a: &Path, b: &Path) -> std::io::Result<()> {
    let mut aside = a.as_os_str().to_owned();
    aside.push(".old");
    let aside = PathBuf::from(aside);
    std::fs::rename(b, &aside)?;
    if let Err(e) = std::fs::rename(a, b) {
        let _ = std::fs::rename(&aside, b);
        return Err(e);
    }
    std::fs::rename(&aside, a)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("recede-output-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn run_directory_replaces_an_earlier_run_whole() {
        let root = scratch("replace");
        let target = root.join("run");
        std::fs::create_dir(&target).unwrap();
        std::fs::write(target.join("track.csv"), "old").unwrap();
        std::fs::write(target.join("summary.json"), "old").unwrap();
        let run = RunDirectory::prepare(&target).unwrap();
        std::fs::write(run.file("track.csv"), "new").unwrap();
        run.commit().unwrap();
        assert_eq!(
            std::fs::read_to_string(target.join("track.csv")).unwrap(),
            "new"
        );
        // The old summary does not stay next to the new log.
        assert!(!target.join("summary.json").exists());
        // Nothing is left beside the target.
        let left: Vec<_> = std::fs::read_dir(&root).unwrap().collect();
        assert_eq!(left.len(), 1);
    }

    #[test]
    fn run_directory_refuses_foreign_content_before_the_run() {
        let root = scratch("foreign");
        std::fs::write(root.join("notes.txt"), "mine").unwrap();
        let err = RunDirectory::prepare(&root).unwrap_err();
        assert!(
            matches!(err, OutputError::ForeignContent { ref entry, .. } if entry == "notes.txt"),
            "{err}"
        );
        let file = root.join("notes.txt");
        assert!(matches!(
            RunDirectory::prepare(&file),
            Err(OutputError::NotADirectory(_))
        ));
    }

    #[test]
    fn run_directory_dropped_uncommitted_leaves_nothing() {
        let root = scratch("dropped");
        let target = root.join("run");
        let run = RunDirectory::prepare(&target).unwrap();
        std::fs::write(run.file("track.csv"), "partial").unwrap();
        drop(run);
        assert!(!target.exists());
        assert_eq!(std::fs::read_dir(&root).unwrap().count(), 0);
    }

    #[test]
    fn concurrent_commits_leave_one_whole_run() {
        let root = scratch("concurrent");
        let target = root.join("run");
        let threads: Vec<_> = (0..8)
            .map(|i| {
                let target = target.clone();
                std::thread::spawn(move || {
                    let run = RunDirectory::prepare(&target).unwrap();
                    for name in ["track.csv", "summary.json"] {
                        std::fs::write(run.file(name), format!("{i}")).unwrap();
                    }
                    run.commit().unwrap();
                })
            })
            .collect();
        for t in threads {
            t.join().unwrap();
        }
        let csv = std::fs::read_to_string(target.join("track.csv")).unwrap();
        let summary = std::fs::read_to_string(target.join("summary.json")).unwrap();
        assert_eq!(csv, summary, "files of two runs mixed");
        assert_eq!(std::fs::read_dir(&root).unwrap().count(), 1);
    }
}
