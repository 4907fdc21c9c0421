//! Small files written whole: a reader (a resumed learner, the grid runner, a person) sees the
//! old version or the new one, never a torn mix. And the exclusive lock of a folder.

use std::io::{Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::path::Path;

use anyhow::Context;

/// Writes `bytes` to `path` through a temporary file in the same folder, `fsync`ed and renamed
/// over `path`. On any error `path` keeps what it held, and the error names the file.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp");
    let mut file = std::fs::File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    file.write_all(bytes)
        .and_then(|_| file.sync_all())
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display()))
}

/// An exclusive `flock` on a lock file, released when dropped (or when the process ends,
/// however it ends). The holder's pid is written into the file, so a refusal can name it.
#[derive(Debug)]
pub struct ExclusiveLock {
    file: std::fs::File,
}

impl ExclusiveLock {
    /// Takes the lock of `path` (creating the file), or `Ok(Err(pid))` with the holder's pid
    /// as it wrote it (0 where it wrote none) if another open file holds it.
    pub fn try_acquire(path: &Path) -> anyhow::Result<Result<Self, u32>> {
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        // SAFETY: flock on a file descriptor this function owns.
        let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
        if rc != 0 {
            let err = std::io::Error::last_os_error();
            if err.raw_os_error() == Some(libc::EWOULDBLOCK) {
                let mut text = String::new();
                let _ = file.read_to_string(&mut text);
                return Ok(Err(text.trim().parse().unwrap_or(0)));
            }
            return Err(err).with_context(|| format!("cannot lock {}", path.display()));
        }
        let pid = std::process::id().to_string();
        file.set_len(0)
            .and_then(|_| file.rewind())
            .and_then(|_| file.write_all(pid.as_bytes()))
            .with_context(|| format!("cannot write {}", path.display()))?;
        Ok(Ok(Self { file }))
    }

    /// The lock's file descriptor, for a child process to inherit.
    pub fn raw_fd(&self) -> i32 {
        self.file.as_raw_fd()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_held_lock_is_refused_with_the_holders_pid_and_freed_on_drop() {
        let dir = std::env::temp_dir().join(format!("acr-lock-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("learner.lock");
        let held = ExclusiveLock::try_acquire(&path).unwrap().expect("free at first");
        // A second open file of the same process is refused as another process would be.
        assert_eq!(ExclusiveLock::try_acquire(&path).unwrap().unwrap_err(), std::process::id());
        drop(held);
        assert!(ExclusiveLock::try_acquire(&path).unwrap().is_ok(), "free after drop");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_write_replaces_the_file_whole_and_a_failed_one_keeps_it() {
        let dir = std::env::temp_dir().join(format!("acr-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("config.toml");
        write_atomically(&path, b"old").unwrap();
        write_atomically(&path, b"new contents").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new contents");
        assert!(!path.with_extension("tmp").exists(), "no temporary left behind");
        // The temporary's place is taken by a folder: the write fails, names the file, and
        // the old contents stay.
        std::fs::create_dir(path.with_extension("tmp")).unwrap();
        let err = write_atomically(&path, b"lost").unwrap_err();
        assert!(format!("{err:#}").contains("config.tmp"), "{err:#}");
        assert_eq!(std::fs::read(&path).unwrap(), b"new contents");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
