//! Writing rendered images: EXR keeps linear floats; PNG is 8-bit sRGB.

use std::path::Path;

use crate::texture::linear_to_srgb;

/// Write an (h, w, c) float image, c ∈ {1, 3, 4}, choosing the format by extension.
pub fn save(path: &Path, width: usize, height: usize, channels: usize, data: &[f32]) -> Result<(), String> {
    if data.len() != width * height * channels || !matches!(channels, 1 | 3 | 4) {
        return Err(format!("image data of {} values does not match {width}×{height}×{channels}", data.len()));
    }
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let rgba: Vec<f32> = (0..width * height)
        .flat_map(|i| {
            let p = &data[i * channels..(i + 1) * channels];
            match channels {
                1 => [p[0], p[0], p[0], 1.0],
                3 => [p[0], p[1], p[2], 1.0],
                _ => [p[0], p[1], p[2], p[3]],
            }
        })
        .collect();
    let (w, h) = (width as u32, height as u32);
    match ext.as_str() {
        "exr" | "hdr" => {
            let img = image::Rgba32FImage::from_raw(w, h, rgba).ok_or("bad image size")?;
            let img = image::DynamicImage::ImageRgba32F(img);
            let img = if ext == "hdr" { image::DynamicImage::ImageRgb32F(img.to_rgb32f()) } else { img };
            img.save(path).map_err(|e| format!("cannot write '{}': {e}", path.display()))
        }
        "png" | "jpg" | "jpeg" | "tif" | "tiff" => {
            let bytes: Vec<u8> = rgba
                .chunks(4)
                .flat_map(|p| {
                    let q = |v: f32| (linear_to_srgb(if v.is_finite() { v } else { 0.0 }) * 255.0 + 0.5) as u8;
                    [q(p[0]), q(p[1]), q(p[2]), (p[3].clamp(0.0, 1.0) * 255.0 + 0.5) as u8]
                })
                .collect();
            let img = image::RgbaImage::from_raw(w, h, bytes).ok_or("bad image size")?;
            let img = image::DynamicImage::ImageRgba8(img);
            let img = if ext.starts_with("jp") { image::DynamicImage::ImageRgb8(img.to_rgb8()) } else { img };
            img.save(path).map_err(|e| format!("cannot write '{}': {e}", path.display()))
        }
        other => Err(format!("unknown image format '.{other}' for '{}' (use .exr, .png, .jpg, .tif or .hdr)", path.display())),
    }
}
