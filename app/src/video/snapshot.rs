//! Endoscope snapshots: a frame saved as a PNG named by UTC time.

/// Writes `frame` as a PNG named `endoscope-YYYYMMDD-HHMMSS.mmm.png` (UTC)
/// in `dir`, and returns the path. The name's time is passed in.
///
/// # Errors
/// The directory cannot be made or the file written, in words.
pub fn save_snapshot(
    dir: &std::path::Path,
    width: u32,
    height: u32,
    rgba: &[u8],
    at: jiff::Timestamp,
) -> Result<std::path::PathBuf, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let name = format!("endoscope-{}.png", at.strftime("%Y%m%d-%H%M%S%.3f"));
    let path = dir.join(name);
    let img =
        image::RgbaImage::from_raw(width, height, rgba.to_vec()).ok_or_else(|| "the frame's size does not match its pixels".to_owned())?;
    // write beside, then rename: a half-written PNG never carries the name
    let tmp = path.with_extension("png.part");
    img.save_with_format(&tmp, image::ImageFormat::Png)
        .map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, &path).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snapshot_names_carry_the_time_and_the_file_is_a_png() {
        let dir = std::env::temp_dir().join(format!("dissector-snap-{}", std::process::id()));
        let at: jiff::Timestamp = "2026-12-13T08:09:10.123Z".parse().unwrap();
        let px: Vec<u8> = (0..4 * 3 * 2).map(|k| k as u8).collect();
        let path = save_snapshot(&dir, 3, 2, &px, at).unwrap();
        assert_eq!(path.file_name().unwrap(), "endoscope-20261213-080910.123.png");
        let back = image::open(&path).unwrap().to_rgba8();
        assert_eq!(back.dimensions(), (3, 2));
        assert_eq!(back.into_raw(), px);
        assert!(save_snapshot(&dir, 4, 2, &px, at).is_err(), "a wrong size is refused");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
