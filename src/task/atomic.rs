//! Atomic file output: every file ropa writes goes through [`AtomicFile`] (or the one-call helpers
//! [`write`], [`copy`], [`write_png`]). The bytes go to a temporary file beside the target whose name
//! carries ropa's marker (`.NAME.ropa-tmp-PID-N`); [`AtomicFile::commit`] flushes, fsyncs the file,
//! renames it over the target (or, without `overwrite`, links it there so an existing file is never
//! replaced) and fsyncs the directory. A file that is dropped without a commit removes its temporary
//! file, so a failed or interrupted write leaves the target as it was.
//!
//! Only names carrying the marker are ever removed as stale temporaries ([`is_ropa_temporary`]);
//! a user's own `.something.tmp-…` files are not ropa's and are left alone.

use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// The marker in every temporary file name ropa creates.
pub const TEMP_MARKER: &str = ".ropa-tmp-";

/// Errors of atomic output; each names the path.
#[derive(Debug, thiserror::Error)]
pub enum AtomicError {
    /// An I/O operation failed.
    #[error("{path}: {what}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// The cause.
        source: std::io::Error,
    },
    /// The target is refused (an input of the job, an existing file without `overwrite`).
    #[error("{path}: {what}")]
    Refused {
        /// The target.
        path: PathBuf,
        /// Why.
        what: String,
    },
}

/// How a target may be written.
#[derive(Debug, Clone, Default)]
pub struct Policy {
    /// Replace an existing target.
    pub overwrite: bool,
    /// Files the target must not be (the job's inputs); compared canonicalised.
    pub inputs: Vec<PathBuf>,
}

impl Policy {
    /// Replace an existing target.
    pub fn overwrite() -> Self {
        Policy {
            overwrite: true,
            inputs: Vec::new(),
        }
    }
}

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// Is `name` (a file name) a temporary file of ropa's?
pub fn is_ropa_temporary(name: &str) -> bool {
    name.starts_with('.') && name.contains(TEMP_MARKER)
}

/// The canonical form of a path that may not exist yet (its directory must).
fn canonical_target(path: &Path) -> Result<PathBuf, AtomicError> {
    if let Ok(p) = path.canonicalize() {
        return Ok(p);
    }
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
        _ => PathBuf::from("."),
    };
    let name = path.file_name().ok_or_else(|| AtomicError::Refused {
        path: path.to_owned(),
        what: "not a file path".into(),
    })?;
    let dir = parent.canonicalize().map_err(|source| AtomicError::Io {
        path: parent.clone(),
        what: "cannot resolve the output directory",
        source,
    })?;
    Ok(dir.join(name))
}

/// A file being written atomically (see the module doc).
#[derive(Debug)]
pub struct AtomicFile {
    target: PathBuf,
    tmp: PathBuf,
    file: Option<BufWriter<File>>,
    overwrite: bool,
    /// Moved into place: the temporary no longer exists.
    committed: bool,
}

impl AtomicFile {
    /// Start writing `target` (its directory must exist) under `policy`.
    pub fn create(target: &Path, policy: &Policy) -> Result<Self, AtomicError> {
        let canonical = canonical_target(target)?;
        for input in &policy.inputs {
            if input.canonicalize().is_ok_and(|i| i == canonical) {
                return Err(AtomicError::Refused {
                    path: target.to_owned(),
                    what: format!("refusing to overwrite the input {}", input.display()),
                });
            }
        }
        if !policy.overwrite && canonical.exists() {
            return Err(AtomicError::Refused {
                path: target.to_owned(),
                what: "exists (refusing to replace it)".into(),
            });
        }
        let name = canonical
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let dir = canonical.parent().map(Path::to_owned).unwrap_or_default();
        let tmp = dir.join(format!(
            ".{name}{TEMP_MARKER}{}-{}",
            std::process::id(),
            COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .map_err(|source| AtomicError::Io {
                path: tmp.clone(),
                what: "cannot create the temporary file",
                source,
            })?;
        Ok(AtomicFile {
            target: canonical,
            tmp,
            file: Some(BufWriter::with_capacity(1 << 20, file)),
            overwrite: policy.overwrite,
            committed: false,
        })
    }

    /// The final path.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// The temporary path (for error messages).
    pub fn temporary(&self) -> &Path {
        &self.tmp
    }

    fn inner(&mut self) -> std::io::Result<&mut BufWriter<File>> {
        self.file
            .as_mut()
            .ok_or_else(|| std::io::Error::other("the file was already committed"))
    }

    /// Flush, fsync, move into place, fsync the directory; returns the size in bytes. On an error
    /// (a full disk while flushing, say) the temporary is removed like a dropped file's.
    pub fn commit(mut self) -> Result<u64, AtomicError> {
        let io = |path: &Path, what: &'static str| {
            let path = path.to_owned();
            move |source| AtomicError::Io { path, what, source }
        };
        let buffered = self.file.take().ok_or_else(|| AtomicError::Refused {
            path: self.target.clone(),
            what: "already committed".into(),
        })?;
        let file = buffered
            .into_inner()
            .map_err(|e| e.into_error())
            .map_err(io(&self.tmp, "cannot write"))?;
        file.sync_all().map_err(io(&self.tmp, "cannot fsync"))?;
        let bytes = file.metadata().map_err(io(&self.tmp, "cannot stat"))?.len();
        drop(file);
        if self.overwrite {
            std::fs::rename(&self.tmp, &self.target)
                .map_err(io(&self.target, "cannot rename into place"))?;
            self.committed = true;
        } else {
            std::fs::hard_link(&self.tmp, &self.target)
                .map_err(io(&self.target, "cannot create (does it exist now?)"))?;
            self.committed = true;
            std::fs::remove_file(&self.tmp).map_err(io(&self.tmp, "cannot remove"))?;
        }
        sync_dir(self.target.parent().unwrap_or(Path::new(".")))?;
        Ok(bytes)
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.inner()?.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner()?.flush()
    }
}

impl Seek for AtomicFile {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.inner()?.seek(pos)
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        drop(self.file.take());
        if !self.committed {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// An episode file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeOutputError {
    /// The file.
    #[error(transparent)]
    File(#[from] AtomicError),
    /// The episode.
    #[error(transparent)]
    Episode(#[from] crate::episode::EpisodeError),
}

/// Start writing an episode file atomically under `policy` (the episode's own source is refused
/// too); finish it with [`finish_episode`], or drop it to leave nothing behind.
pub fn create_episode(
    path: &Path,
    config: &crate::episode::EpisodeConfig,
    meta: &crate::episode::EpisodeMeta,
    options: &crate::episode::WriteOptions,
    policy: &Policy,
) -> Result<crate::episode::EpisodeWriter<AtomicFile>, EpisodeOutputError> {
    let mut policy = policy.clone();
    policy.inputs.extend(meta.source.iter().cloned());
    let file = AtomicFile::create(path, &policy)?;
    Ok(crate::episode::EpisodeWriter::new(
        file, path, config, meta, options,
    )?)
}

/// Finish an episode file started by [`create_episode`] and move it into place.
pub fn finish_episode(
    writer: crate::episode::EpisodeWriter<AtomicFile>,
) -> Result<crate::episode::WriteReport, EpisodeOutputError> {
    let (file, report) = writer.finish()?;
    file.commit()?;
    Ok(report)
}

/// Write a whole episode file atomically.
pub fn write_episode(
    path: &Path,
    config: &crate::episode::EpisodeConfig,
    episode: &crate::episode::Episode,
    options: &crate::episode::WriteOptions,
    policy: &Policy,
) -> Result<crate::episode::WriteReport, EpisodeOutputError> {
    let mut w = create_episode(path, config, &episode.meta, options, policy)?;
    for step in &episode.steps {
        w.write_step(step)?;
    }
    finish_episode(w)
}

/// Fsync a directory (so a rename in it survives a power cut).
pub fn sync_dir(dir: &Path) -> Result<(), AtomicError> {
    let d = File::open(dir).map_err(|source| AtomicError::Io {
        path: dir.to_owned(),
        what: "cannot open the directory",
        source,
    })?;
    d.sync_all().map_err(|source| AtomicError::Io {
        path: dir.to_owned(),
        what: "cannot fsync the directory",
        source,
    })
}

/// Write `bytes` to `path` atomically, replacing it.
pub fn write(path: &Path, bytes: &[u8]) -> Result<u64, AtomicError> {
    let mut f = AtomicFile::create(path, &Policy::overwrite())?;
    f.write_all(bytes).map_err(|source| AtomicError::Io {
        path: f.temporary().to_owned(),
        what: "cannot write",
        source,
    })?;
    f.commit()
}

/// Copy `from` to `to` atomically, replacing `to`.
pub fn copy(from: &Path, to: &Path) -> Result<u64, AtomicError> {
    let mut src = File::open(from).map_err(|source| AtomicError::Io {
        path: from.to_owned(),
        what: "cannot open",
        source,
    })?;
    let mut f = AtomicFile::create(to, &Policy::overwrite())?;
    std::io::copy(&mut src, &mut f).map_err(|source| AtomicError::Io {
        path: f.temporary().to_owned(),
        what: "cannot copy into",
        source,
    })?;
    f.commit()
}

/// Encode `image` as PNG into `path` atomically, replacing it.
pub fn write_png(path: &Path, image: &image::RgbImage) -> Result<u64, AtomicError> {
    let mut f = AtomicFile::create(path, &Policy::overwrite())?;
    let tmp = f.temporary().to_owned();
    image
        .write_to(&mut f, image::ImageFormat::Png)
        .map_err(|e| AtomicError::Io {
            path: tmp,
            what: "cannot encode PNG",
            source: std::io::Error::other(e.to_string()),
        })?;
    f.commit()
}

/// A fresh temporary folder beside `target` (`.<name>.ropa-tmp-<pid>`, an earlier one of this
/// process removed), for a folder built whole and then renamed into place.
pub fn temporary_folder(target: &Path) -> Result<PathBuf, AtomicError> {
    let parent = match target.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = parent.join(format!(".{name}{TEMP_MARKER}{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|source| AtomicError::Io {
            path: tmp.clone(),
            what: "cannot remove an earlier temporary folder",
            source,
        })?;
    }
    Ok(tmp)
}

/// Remove ropa's temporary files (names carrying [`TEMP_MARKER`]) from `dir`, not recursively; other
/// files are never touched. Returns how many were removed.
pub fn remove_stale_temporaries(dir: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut n = 0;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if is_ropa_temporary(&name) && e.file_type().is_ok_and(|t| t.is_file()) {
            n += usize::from(std::fs::remove_file(e.path()).is_ok());
        }
    }
    n
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ropa-atomic-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// A commit that fails (here: the target appeared meanwhile; a full disk fails the same way while
    /// flushing) removes its temporary.
    #[test]
    fn a_failed_commit_leaves_no_temporary() {
        let d = scratch("failed");
        let target = d.join("out.bin");
        let mut f = AtomicFile::create(&target, &Policy::default()).unwrap();
        f.write_all(b"mine").unwrap();
        std::fs::write(&target, b"theirs").unwrap();
        assert!(f.commit().is_err());
        assert_eq!(std::fs::read(&target).unwrap(), b"theirs");
        let names: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .flatten()
            .map(|e| e.file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
    }

    #[test]
    fn a_dropped_file_leaves_nothing_and_a_committed_one_replaces_the_target() {
        let d = scratch("commit");
        let target = d.join("out.bin");
        std::fs::write(&target, b"old").unwrap();
        {
            let mut f = AtomicFile::create(&target, &Policy::overwrite()).unwrap();
            f.write_all(b"half").unwrap();
        }
        assert_eq!(std::fs::read(&target).unwrap(), b"old");
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 1);
        assert_eq!(write(&target, b"new").unwrap(), 3);
        assert_eq!(std::fs::read(&target).unwrap(), b"new");
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 1);
    }

    #[test]
    fn without_overwrite_an_existing_file_or_an_input_is_refused() {
        let d = scratch("refuse");
        let target = d.join("a.mcap");
        std::fs::write(&target, b"x").unwrap();
        assert!(matches!(
            AtomicFile::create(&target, &Policy::default()),
            Err(AtomicError::Refused { .. })
        ));
        let policy = Policy {
            overwrite: true,
            inputs: vec![d.join("./a.mcap")],
        };
        let err = AtomicFile::create(&target, &policy).unwrap_err();
        assert!(err.to_string().contains("input"), "{err}");
        assert_eq!(std::fs::read(&target).unwrap(), b"x");
    }

    #[test]
    fn only_marked_temporaries_are_removed() {
        let d = scratch("stale");
        std::fs::write(d.join(".a.mcap.ropa-tmp-1-0"), b"").unwrap();
        std::fs::write(d.join(".notes.tmp-7"), b"mine").unwrap();
        std::fs::create_dir(d.join(".dir.ropa-tmp-1-1")).unwrap();
        assert_eq!(remove_stale_temporaries(&d), 1);
        assert!(d.join(".notes.tmp-7").is_file());
        assert!(d.join(".dir.ropa-tmp-1-1").is_dir());
    }
}
