//! Atomic file writes: a temporary file in the destination folder, synced, then renamed over the
//! destination, so an interrupted write never leaves a half-written file behind.

use std::io::Write;
use std::path::Path;

use crate::error::{Result, ViewerError};

/// Writes `bytes` to `path` atomically, creating the parent folder if needed.
///
/// # Errors
/// [`ViewerError::File`] naming the file that could not be created, written or renamed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(dir).map_err(|e| ViewerError::file(dir, e))?;
    let mut tmp = tempfile::Builder::new()
        .prefix(".velvet-")
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(|e| ViewerError::file(dir, format!("cannot create a temporary file: {e}")))?;
    tmp.write_all(bytes).map_err(|e| ViewerError::file(tmp.path(), e))?;
    // Temporary files are private; the result gets the usual permissions of a new file.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::Permissions::from_mode(0o644);
        tmp.as_file().set_permissions(mode).map_err(|e| ViewerError::file(tmp.path(), e))?;
    }
    tmp.as_file().sync_all().map_err(|e| ViewerError::file(tmp.path(), e))?;
    tmp.persist(path).map_err(|e| ViewerError::file(path, e.error))?;
    Ok(())
}

/// Encodes an RGBA8 image (rows top to bottom) as PNG and writes it atomically.
///
/// # Errors
/// When the buffer does not hold `width * height * 4` bytes, or on a write failure.
pub fn write_png(path: &Path, width: u32, height: u32, rgba: &[u8]) -> Result<()> {
    let img = image::RgbaImage::from_raw(width, height, rgba.to_vec()).ok_or_else(|| {
        ViewerError::file(
            path,
            format!("{} bytes are not a {width}x{height} RGBA image", rgba.len()),
        )
    })?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| ViewerError::file(path, format!("cannot encode PNG: {e}")))?;
    write_atomic(path, &png)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_replaces_and_leaves_no_temporary_files() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sub").join("f.txt");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(p.parent().unwrap()).unwrap().collect();
        assert_eq!(names.len(), 1, "only the destination remains");
    }

    #[test]
    fn png_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.png");
        let rgba: Vec<u8> = (0..2 * 3 * 4).map(|i| (i * 10) as u8).collect();
        write_png(&p, 2, 3, &rgba).unwrap();
        let back = image::open(&p).unwrap().to_rgba8();
        assert_eq!((back.width(), back.height()), (2, 3));
        assert_eq!(back.into_raw(), rgba);
        assert!(write_png(&p, 5, 5, &rgba).is_err());
    }
}
