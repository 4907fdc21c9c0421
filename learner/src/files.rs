//! Small files written whole: a reader (a resumed learner, the grid runner, a person) sees the
//! old version or the new one, never a torn mix.

use std::io::Write;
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

#[cfg(test)]
mod tests {
    use super::*;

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
