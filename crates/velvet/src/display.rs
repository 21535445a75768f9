//! Turning linear BTF values into pictures, and small argument parsers.

use std::path::Path;

use anyhow::{Context, Result, bail};
use image::{ImageBuffer, Rgb, Rgb32FImage, RgbImage};

/// sRGB encoding of a linear value in [0, 1] (IEC 61966-2-1).
pub fn srgb_encode(x: f32) -> f32 {
    let x = x.clamp(0.0, 1.0);
    if x <= 0.003_130_8 { 12.92 * x } else { 1.055 * x.powf(1.0 / 2.4) - 0.055 }
}

/// 8-bit sRGB of a linear RGB value multiplied by `exposure`, clamped.
pub fn to_srgb8(rgb: [f32; 3], exposure: f32) -> [u8; 3] {
    let f = |x: f32| {
        let v = if x.is_finite() { x * exposure } else { 0.0 };
        (srgb_encode(v) * 255.0 + 0.5) as u8
    };
    [f(rgb[0]), f(rgb[1]), f(rgb[2])]
}

/// Default display exposure for BTF values: pi, so a white Lambertian texel lit from straight
/// above (B = cos(0) / pi) shows as white.
pub const DEFAULT_EXPOSURE: f32 = std::f32::consts::PI;

/// Write a `width x height` linear image: `.exr` keeps linear floats, anything else is tone
/// mapped (`exposure`, clamp, sRGB) to 8 bits in the format the extension names (PNG, JPEG).
pub fn write_image(
    path: &Path,
    width: u32,
    height: u32,
    pixels: &[[f32; 3]],
    exposure: f32,
) -> Result<()> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let tmp_dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let tmp = tempfile::Builder::new()
        .prefix(".velvet-")
        .suffix(&format!(".{ext}"))
        .tempfile_in(tmp_dir)
        .with_context(|| format!("cannot create a file in {}", tmp_dir.display()))?;
    match ext.as_str() {
        "exr" => {
            let img: Rgb32FImage =
                ImageBuffer::from_fn(width, height, |x, y| Rgb(pixels[(y * width + x) as usize]));
            img.save_with_format(tmp.path(), image::ImageFormat::OpenExr)
        }
        "png" | "jpg" | "jpeg" => {
            let img: RgbImage = ImageBuffer::from_fn(width, height, |x, y| {
                Rgb(to_srgb8(pixels[(y * width + x) as usize], exposure))
            });
            let fmt = if ext == "png" { image::ImageFormat::Png } else { image::ImageFormat::Jpeg };
            img.save_with_format(tmp.path(), fmt)
        }
        _ => bail!("{}: unknown image type (use .png, .jpg or .exr)", path.display()),
    }
    .with_context(|| format!("cannot write {}", path.display()))?;
    tmp.persist(path).with_context(|| format!("cannot write {}", path.display()))?;
    publish_permissions(path);
    Ok(())
}

/// Writes an 8-bit RGBA image (rows top to bottom, already display encoded) as PNG, through a
/// temporary file renamed into place.
pub fn write_png_rgba8(path: &Path, width: u32, height: u32, rgba: &[u8]) -> Result<()> {
    let tmp_dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let tmp = tempfile::Builder::new()
        .prefix(".velvet-")
        .suffix(".png")
        .tempfile_in(tmp_dir)
        .with_context(|| format!("cannot create a file in {}", tmp_dir.display()))?;
    let img = image::RgbaImage::from_raw(width, height, rgba.to_vec())
        .ok_or_else(|| anyhow::anyhow!("image buffer of the wrong size"))?;
    img.save_with_format(tmp.path(), image::ImageFormat::Png)
        .with_context(|| format!("cannot write {}", path.display()))?;
    tmp.persist(path).with_context(|| format!("cannot write {}", path.display()))?;
    publish_permissions(path);
    Ok(())
}

/// Temporary files are created private (0600); give a finished output the usual 0644.
pub fn publish_permissions(path: &Path) {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let _ = std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o644));
    }
    #[cfg(not(unix))]
    let _ = path;
}

/// Parse `A,B` into two values.
pub fn parse_pair<T: std::str::FromStr>(s: &str, what: &str) -> Result<(T, T)> {
    let mut it = s.split(',');
    let (Some(a), Some(b), None) = (it.next(), it.next(), it.next()) else {
        bail!("{what}: expected two comma-separated values, got `{s}`");
    };
    let p = |v: &str| {
        v.trim().parse::<T>().map_err(|_| anyhow::anyhow!("{what}: `{v}` is not a valid number"))
    };
    Ok((p(a)?, p(b)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_matches_the_standard() {
        assert_eq!(srgb_encode(0.0), 0.0);
        assert!((srgb_encode(1.0) - 1.0).abs() < 1e-6);
        assert!((srgb_encode(0.5) - 0.735_356_9).abs() < 1e-5);
        assert!((srgb_encode(0.002) - 0.025_84).abs() < 1e-5);
        assert_eq!(to_srgb8([1.0 / DEFAULT_EXPOSURE; 3], DEFAULT_EXPOSURE), [255; 3]);
        assert_eq!(to_srgb8([f32::NAN, -1.0, 2.0], 1.0), [0, 0, 255]);
    }

    #[test]
    fn pairs_parse() {
        assert_eq!(parse_pair::<u32>("3,4", "x").unwrap(), (3, 4));
        assert_eq!(parse_pair::<f32>(" 1.5, -2", "x").unwrap(), (1.5, -2.0));
        assert!(parse_pair::<u32>("3", "x").is_err());
        assert!(parse_pair::<u32>("3,4,5", "x").is_err());
        assert!(parse_pair::<u32>("a,4", "x").is_err());
    }
}

/// A contact sheet: `tiles` images of `w x h` linear RGB pixels each, laid out in `columns`
/// columns (row-major in the given order), each scaled up by `scale` (nearest neighbour) and
/// separated by `gap` pixels of dark grey.
pub fn contact_sheet(
    tiles: &[Vec<[f32; 3]>],
    w: u32,
    h: u32,
    columns: u32,
    scale: u32,
    gap: u32,
) -> (u32, u32, Vec<[f32; 3]>) {
    let columns = columns.clamp(1, tiles.len().max(1) as u32);
    let rows = (tiles.len() as u32).div_ceil(columns).max(1);
    let (tw, th) = (w * scale, h * scale);
    let sw = columns * tw + (columns + 1) * gap;
    let sh = rows * th + (rows + 1) * gap;
    let mut out = vec![[0.02f32; 3]; (sw * sh) as usize];
    for (i, tile) in tiles.iter().enumerate() {
        let (cx, cy) = (i as u32 % columns, i as u32 / columns);
        let (ox, oy) = (gap + cx * (tw + gap), gap + cy * (th + gap));
        for y in 0..th {
            for x in 0..tw {
                out[((oy + y) * sw + ox + x) as usize] =
                    tile[((y / scale) * w + x / scale) as usize];
            }
        }
    }
    (sw, sh, out)
}

#[cfg(test)]
mod sheet_tests {
    use super::*;

    #[test]
    fn contact_sheet_places_tiles() {
        let a = vec![[1.0, 0.0, 0.0]; 4];
        let b = vec![[0.0, 1.0, 0.0]; 4];
        let c = vec![[0.0, 0.0, 1.0]; 4];
        let (w, h, px) = contact_sheet(&[a, b, c], 2, 2, 2, 3, 1);
        assert_eq!((w, h), (2 * 6 + 3, 2 * 6 + 3));
        assert_eq!(px[(w + 1) as usize], [1.0, 0.0, 0.0]);
        assert_eq!(px[(w + 1 + 6 + 1) as usize], [0.0, 1.0, 0.0]);
        assert_eq!(px[((1 + 6 + 1) * w + 1) as usize], [0.0, 0.0, 1.0]);
        assert_eq!(px[0], [0.02; 3]);
        // The empty fourth cell stays background.
        assert_eq!(px[((1 + 6 + 1) * w + 8) as usize], [0.02; 3]);
    }
}
