//! Careful file access for untrusted paths: reading only regular files within a stated size, and writing
//! through an exclusive temporary file in the same directory, atomically renamed over the target.
//!
//! Reading: a manifest entry, a profile or a WAV path can name a FIFO (opening blocks forever), a device
//! (`/dev/zero` never ends) or a symlink to one. [`open_regular`] opens without blocking, checks the opened
//! handle (not the path, which could change in between) is a regular file, and bounds its length.
//!
//! Writing: a predictable temporary name (`out.tmp`) can be pre-created as a symlink by another user, and a
//! rename over a device node replaces the device. [`AtomicFile`] creates its temporary file with a random name
//! and `O_EXCL` (tempfile's `NamedTempFile::new_in`, which never follows a symlink), refuses targets that exist
//! and are not regular files, and renames only on [`AtomicFile::commit`]; dropped uncommitted (an error, a
//! panic, Ctrl-C unwinding), the temporary file is removed and the target is untouched.

use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum SafeIoError {
    #[error("cannot open {path}")]
    Open {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} is not a regular file ({kind})")]
    NotRegular { path: PathBuf, kind: &'static str },
    #[error("{path} is {len} bytes, more than the {limit} allowed here")]
    TooLarge { path: PathBuf, len: u64, limit: u64 },
    #[error("cannot read {path}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write {path}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("refusing to replace {path}: it is not a regular file ({kind})")]
    WouldReplace { path: PathBuf, kind: &'static str },
}

fn kind_of(ft: std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if ft.is_fifo() {
            return "a FIFO";
        }
        if ft.is_char_device() {
            return "a character device";
        }
        if ft.is_block_device() {
            return "a block device";
        }
        if ft.is_socket() {
            return "a socket";
        }
    }
    if ft.is_dir() {
        "a directory"
    } else if ft.is_symlink() {
        "a symlink"
    } else if ft.is_file() {
        "a regular file"
    } else {
        "not a regular file"
    }
}

/// Opens `path` for reading if it is a regular file (after following symlinks) of at most `limit` bytes.
/// Returns the file and its length. Never blocks on a FIFO.
pub fn open_regular(path: &Path, limit: u64) -> Result<(File, u64), SafeIoError> {
    let mut opts = std::fs::OpenOptions::new();
    opts.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        // O_NONBLOCK: opening a FIFO without a writer returns at once instead of waiting forever.
        opts.custom_flags(libc::O_NONBLOCK);
    }
    let file = opts.open(path).map_err(|source| SafeIoError::Open {
        path: path.to_path_buf(),
        source,
    })?;
    let meta = file.metadata().map_err(|source| SafeIoError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    if !meta.is_file() {
        return Err(SafeIoError::NotRegular {
            path: path.to_path_buf(),
            kind: kind_of(meta.file_type()),
        });
    }
    if meta.len() > limit {
        return Err(SafeIoError::TooLarge {
            path: path.to_path_buf(),
            len: meta.len(),
            limit,
        });
    }
    Ok((file, meta.len()))
}

/// Reads a whole regular file of at most `limit` bytes (reads at most `limit` bytes even if it grows).
pub fn read_regular(path: &Path, limit: u64) -> Result<Vec<u8>, SafeIoError> {
    let (file, len) = open_regular(path, limit)?;
    let mut out = Vec::with_capacity(len as usize);
    file.take(limit)
        .read_to_end(&mut out)
        .map_err(|source| SafeIoError::Read {
            path: path.to_path_buf(),
            source,
        })?;
    Ok(out)
}

/// [`read_regular`] as UTF-8 text.
pub fn read_regular_text(path: &Path, limit: u64) -> Result<String, SafeIoError> {
    let bytes = read_regular(path, limit)?;
    String::from_utf8(bytes).map_err(|e| SafeIoError::Read {
        path: path.to_path_buf(),
        source: std::io::Error::new(std::io::ErrorKind::InvalidData, e),
    })
}

/// A file being written: an exclusive temporary file next to the target, renamed over it by [`commit`].
///
/// [`commit`]: AtomicFile::commit
pub struct AtomicFile {
    target: PathBuf,
    tmp: tempfile::NamedTempFile,
}

impl AtomicFile {
    /// Starts writing `target`. Refuses at once when `target` exists and is not a regular file (checked again
    /// at commit).
    pub fn create(target: &Path) -> Result<AtomicFile, SafeIoError> {
        check_replaceable(target)?;
        let dir = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let name = target
            .file_name()
            .map(|n| format!(".{}.", n.to_string_lossy()))
            .unwrap_or_else(|| ".adamesh.".into());
        let mut builder = tempfile::Builder::new();
        builder.prefix(&name).suffix(".tmp");
        #[cfg(unix)]
        {
            // tempfile creates 0600 files; an output should get the permissions `File::create` gives (0666
            // less the umask), or the renamed file would be readable by its owner only.
            use std::os::unix::fs::PermissionsExt;
            builder.permissions(std::fs::Permissions::from_mode(0o666));
        }
        let tmp = builder
            .tempfile_in(&dir)
            .map_err(|source| SafeIoError::Write {
                path: target.to_path_buf(),
                source,
            })?;
        Ok(AtomicFile {
            target: target.to_path_buf(),
            tmp,
        })
    }

    /// The temporary file, for writing.
    pub fn file(&mut self) -> &mut File {
        self.tmp.as_file_mut()
    }

    /// Flushes to disk and renames over the target.
    pub fn commit(mut self) -> Result<(), SafeIoError> {
        let werr = |path: &Path, source| SafeIoError::Write {
            path: path.to_path_buf(),
            source,
        };
        self.tmp.flush().map_err(|e| werr(&self.target, e))?;
        self.tmp
            .as_file()
            .sync_all()
            .map_err(|e| werr(&self.target, e))?;
        check_replaceable(&self.target)?;
        self.tmp
            .persist(&self.target)
            .map_err(|e| werr(&self.target, e.error))?;
        Ok(())
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.tmp.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.tmp.flush()
    }
}

/// Writes `bytes` to `target` atomically (see [`AtomicFile`]).
pub fn write_atomic(target: &Path, bytes: &[u8]) -> Result<(), SafeIoError> {
    let mut f = AtomicFile::create(target)?;
    f.write_all(bytes).map_err(|source| SafeIoError::Write {
        path: target.to_path_buf(),
        source,
    })?;
    f.commit()
}

/// Ok when `target` does not exist or is a regular file. A symlink is refused too: the rename would replace
/// the link, not the file it names, which is never what the caller meant.
fn check_replaceable(target: &Path) -> Result<(), SafeIoError> {
    match std::fs::symlink_metadata(target) {
        Ok(m) if m.is_file() => Ok(()),
        Ok(m) => Err(SafeIoError::WouldReplace {
            path: target.to_path_buf(),
            kind: kind_of(m.file_type()),
        }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(source) => Err(SafeIoError::Open {
            path: target.to_path_buf(),
            source,
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_regular_files_within_the_limit() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a");
        std::fs::write(&p, b"hello").unwrap();
        assert_eq!(read_regular(&p, 5).unwrap(), b"hello");
        assert!(matches!(
            read_regular(&p, 4),
            Err(SafeIoError::TooLarge { len: 5, .. })
        ));
    }

    #[cfg(unix)]
    #[test]
    fn refuses_fifos_devices_and_links_to_them_without_blocking() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("fifo");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let e = read_regular(&fifo, 1 << 20).unwrap_err();
        assert!(e.to_string().contains("FIFO"), "{e}");
        let link = dir.path().join("zero");
        std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
        let e = read_regular(&link, 1 << 20).unwrap_err();
        assert!(e.to_string().contains("character device"), "{e}");
        assert!(read_regular(dir.path(), 1 << 20).is_err());
    }

    #[test]
    fn atomic_write_replaces_a_file_and_leaves_nothing_on_drop() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.profile");
        std::fs::write(&p, b"old").unwrap();
        write_atomic(&p, b"new").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"new");
        {
            let mut f = AtomicFile::create(&p).unwrap();
            f.write_all(b"partial").unwrap();
            // dropped without commit
        }
        assert_eq!(std::fs::read(&p).unwrap(), b"new");
        let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(left.len(), 1, "temporary files left behind");
    }

    #[cfg(unix)]
    #[test]
    fn atomic_write_gives_the_permissions_file_create_gives() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        std::fs::File::create(&a).unwrap();
        write_atomic(&b, b"x").unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&b), mode(&a));
    }

    #[cfg(unix)]
    #[test]
    fn atomic_write_refuses_devices_and_symlinks() {
        let e = write_atomic(Path::new("/dev/null"), b"x").unwrap_err();
        assert!(e.to_string().contains("character device"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("victim");
        std::fs::write(&target, b"keep").unwrap();
        let link = dir.path().join("out");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        assert!(write_atomic(&link, b"x").is_err());
        assert_eq!(std::fs::read(&target).unwrap(), b"keep");
    }
}
