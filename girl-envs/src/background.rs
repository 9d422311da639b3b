//! Distractor backgrounds: procedural patterns, or natural images decoded with pure-Rust
//! decoders (`png`, `zune-jpeg`), drawn per episode from a seeded stream.

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::options::Distractor;
use crate::render::Frame;
use crate::{EnvError, Result};

/// An RGB image held in memory.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `height × width × 3` bytes, row 0 at the top.
    pub data: Vec<u8>,
}

impl RgbImage {
    /// Nearest-neighbour-free bilinear resize to `width × height`.
    pub fn resized(&self, width: usize, height: usize) -> Self {
        let mut data = vec![0u8; width * height * 3];
        let sx = self.width as f32 / width as f32;
        let sy = self.height as f32 / height as f32;
        for r in 0..height {
            let fy = ((r as f32 + 0.5) * sy - 0.5).clamp(0.0, (self.height - 1) as f32);
            let y0 = fy.floor() as usize;
            let y1 = (y0 + 1).min(self.height - 1);
            let wy = fy - y0 as f32;
            for c in 0..width {
                let fx = ((c as f32 + 0.5) * sx - 0.5).clamp(0.0, (self.width - 1) as f32);
                let x0 = fx.floor() as usize;
                let x1 = (x0 + 1).min(self.width - 1);
                let wx = fx - x0 as f32;
                for k in 0..3 {
                    let p = |y: usize, x: usize| f32::from(self.data[(y * self.width + x) * 3 + k]);
                    let top = p(y0, x0) * (1.0 - wx) + p(y0, x1) * wx;
                    let bot = p(y1, x0) * (1.0 - wx) + p(y1, x1) * wx;
                    data[(r * width + c) * 3 + k] = (top * (1.0 - wy) + bot * wy).round() as u8;
                }
            }
        }
        Self {
            width,
            height,
            data,
        }
    }
}

fn img_err(path: &Path, reason: impl ToString) -> EnvError {
    EnvError::Image {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

/// Decodes a PNG or JPEG file (by extension) into RGB.
pub fn load_image(path: &Path) -> Result<RgbImage> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    match ext.as_str() {
        "png" => load_png(path),
        "jpg" | "jpeg" => load_jpeg(path),
        _ => Err(img_err(
            path,
            "unsupported extension (use .png, .jpg or .jpeg)",
        )),
    }
}

fn load_png(path: &Path) -> Result<RgbImage> {
    let file = File::open(path).map_err(|source| EnvError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut dec = png::Decoder::new(BufReader::new(file));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = dec.read_info().map_err(|e| img_err(path, e))?;
    // png's default decoding limits reject images too large to hold
    let size = reader.output_buffer_size();
    let mut buf = vec![0u8; size];
    let info = reader.next_frame(&mut buf).map_err(|e| img_err(path, e))?;
    let (w, h) = (info.width as usize, info.height as usize);
    if w == 0 || h == 0 {
        return Err(img_err(path, "empty image"));
    }
    let channels = match info.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Indexed => return Err(img_err(path, "palette not expanded")),
    };
    let mut data = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        let line = &buf[y * info.line_size..y * info.line_size + w * channels];
        for px in line.chunks_exact(channels) {
            match channels {
                1 | 2 => data.extend_from_slice(&[px[0]; 3]),
                _ => data.extend_from_slice(&px[..3]),
            }
        }
    }
    Ok(RgbImage {
        width: w,
        height: h,
        data,
    })
}

fn load_jpeg(path: &Path) -> Result<RgbImage> {
    use zune_jpeg::zune_core::bytestream::ZCursor;
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;
    let bytes = std::fs::read(path).map_err(|source| EnvError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let opts = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut dec = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(&bytes[..]), opts);
    let data = dec.decode().map_err(|e| img_err(path, format!("{e:?}")))?;
    let info = dec.info().ok_or_else(|| img_err(path, "no image info"))?;
    let (w, h) = (usize::from(info.width), usize::from(info.height));
    if w == 0 || h == 0 || data.len() != w * h * 3 {
        return Err(img_err(
            path,
            format!("decoded {} bytes for {w}×{h} RGB", data.len()),
        ));
    }
    Ok(RgbImage {
        width: w,
        height: h,
        data,
    })
}

/// Expands files and folders into a sorted list of image files.
pub fn image_files(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let rd = std::fs::read_dir(p).map_err(|source| EnvError::Io {
                path: p.clone(),
                source,
            })?;
            let mut files: Vec<PathBuf> = rd
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| {
                    f.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                        matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg")
                    })
                })
                .collect();
            files.sort();
            out.extend(files);
        } else {
            out.push(p.clone());
        }
    }
    if out.is_empty() {
        return Err(img_err(
            paths.first().map_or(Path::new("."), |p| p.as_path()),
            "no .png/.jpg/.jpeg files found",
        ));
    }
    Ok(out)
}

#[derive(Clone, Debug)]
enum Source {
    Procedural,
    Images(Vec<RgbImage>),
}

#[derive(Clone, Copy, Debug, Default)]
struct Blob {
    x: f32,
    y: f32,
    r: f32,
    vx: f32,
    vy: f32,
    rgb: [f32; 3],
}

/// A per-episode distractor background for `width × height` frames.
#[derive(Clone, Debug)]
pub struct Background {
    source: Source,
    moving: bool,
    width: usize,
    height: usize,
    rng: ChaCha8Rng,
    // Image state: which image, crop offset and drift.
    image: usize,
    off: (f32, f32),
    vel: (f32, f32),
    // Procedural state.
    colors: [[f32; 3]; 2],
    freq: (f32, f32),
    phase: f32,
    blobs: [Blob; 5],
}

impl Background {
    /// Builds the background a [`Distractor`] asks for; `None` for [`Distractor::None`].
    /// Images are decoded and scaled to twice the frame size once, here.
    pub fn new(d: &Distractor, width: usize, height: usize) -> Result<Option<Self>> {
        let (source, moving) = match d {
            Distractor::None => return Ok(None),
            Distractor::Procedural { moving } => (Source::Procedural, *moving),
            Distractor::Images { paths, moving } => {
                let imgs = image_files(paths)?
                    .iter()
                    .map(|p| load_image(p).map(|i| i.resized(2 * width, 2 * height)))
                    .collect::<Result<Vec<_>>>()?;
                (Source::Images(imgs), *moving)
            }
        };
        Ok(Some(Self {
            source,
            moving,
            width,
            height,
            rng: ChaCha8Rng::seed_from_u64(0),
            image: 0,
            off: (0.0, 0.0),
            vel: (0.0, 0.0),
            colors: [[0.0; 3]; 2],
            freq: (0.0, 0.0),
            phase: 0.0,
            blobs: [Blob::default(); 5],
        }))
    }

    /// How many images the background draws from (0 for procedural).
    pub fn image_count(&self) -> usize {
        match &self.source {
            Source::Procedural => 0,
            Source::Images(v) => v.len(),
        }
    }

    /// Reseeds the background's own stream (kept apart from the physics stream, so that a
    /// distractor never changes the task's dynamics).
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed ^ 0xB4C4_D15D_0000_0001);
    }

    /// Draws the next episode's background.
    pub fn new_episode(&mut self) {
        let (w, h) = (self.width as f32, self.height as f32);
        let rng = &mut self.rng;
        let speed = 1.5;
        match &self.source {
            Source::Images(v) => {
                self.image = rng.random_range(0..v.len());
                self.off = (rng.random_range(0.0..w), rng.random_range(0.0..h));
                self.vel = (
                    rng.random_range(-speed..speed),
                    rng.random_range(-speed..speed),
                );
            }
            Source::Procedural => {
                for c in &mut self.colors {
                    *c = [
                        rng.random_range(0.0..255.0),
                        rng.random_range(0.0..255.0),
                        rng.random_range(0.0..255.0),
                    ];
                }
                self.freq = (rng.random_range(-0.6..0.6), rng.random_range(-0.6..0.6));
                self.phase = rng.random_range(0.0..std::f32::consts::TAU);
                for b in &mut self.blobs {
                    *b = Blob {
                        x: rng.random_range(0.0..w),
                        y: rng.random_range(0.0..h),
                        r: rng.random_range(0.08..0.25) * w.min(h),
                        vx: rng.random_range(-speed..speed),
                        vy: rng.random_range(-speed..speed),
                        rgb: [
                            rng.random_range(0.0..255.0),
                            rng.random_range(0.0..255.0),
                            rng.random_range(0.0..255.0),
                        ],
                    };
                }
            }
        }
    }

    /// Moves the background by one step (no-op unless `moving`).
    pub fn advance(&mut self) {
        if !self.moving {
            return;
        }
        let (w, h) = (self.width as f32, self.height as f32);
        let bounce = |p: &mut f32, v: &mut f32, hi: f32| {
            *p += *v;
            if *p < 0.0 || *p > hi {
                *v = -*v;
                *p = p.clamp(0.0, hi);
            }
        };
        match &self.source {
            Source::Images(_) => {
                bounce(&mut self.off.0, &mut self.vel.0, w);
                bounce(&mut self.off.1, &mut self.vel.1, h);
            }
            Source::Procedural => {
                self.phase += 0.15;
                for b in &mut self.blobs {
                    bounce(&mut b.x, &mut b.vx, w);
                    bounce(&mut b.y, &mut b.vy, h);
                }
            }
        }
    }

    /// The background colour at a pixel.
    pub fn pixel(&self, row: usize, col: usize) -> [u8; 3] {
        match &self.source {
            Source::Images(v) => {
                let img = &v[self.image];
                let y = (row + self.off.1 as usize).min(img.height - 1);
                let x = (col + self.off.0 as usize).min(img.width - 1);
                let i = (y * img.width + x) * 3;
                [img.data[i], img.data[i + 1], img.data[i + 2]]
            }
            Source::Procedural => {
                let (x, y) = (col as f32, row as f32);
                let s = 0.5 + 0.5 * (self.freq.0 * x + self.freq.1 * y + self.phase).sin();
                let mut c = [0f32; 3];
                for (k, v) in c.iter_mut().enumerate() {
                    *v = self.colors[0][k] * s + self.colors[1][k] * (1.0 - s);
                }
                for b in &self.blobs {
                    let d2 = (x - b.x).powi(2) + (y - b.y).powi(2);
                    if d2 < b.r * b.r {
                        c = b.rgb;
                    }
                }
                c.map(|v| v.clamp(0.0, 255.0) as u8)
            }
        }
    }

    /// Paints the background into every background pixel of `frame`.
    pub fn paint(&self, frame: &mut Frame) {
        for row in 0..frame.height {
            for col in 0..frame.width {
                let p = row * frame.width + col;
                if frame.background[p] {
                    frame.rgb[p * 3..p * 3 + 3].copy_from_slice(&self.pixel(row, col));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_png(path: &Path, w: u32, h: u32, color: png::ColorType, data: &[u8]) {
        let f = File::create(path).unwrap();
        let mut enc = png::Encoder::new(std::io::BufWriter::new(f), w, h);
        enc.set_color(color);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header().unwrap().write_image_data(data).unwrap();
    }

    #[test]
    fn png_rgb_rgba_and_grey_decode_to_rgb() {
        let dir = std::env::temp_dir().join(format!("girl-envs-png-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        write_png(
            &dir.join("a.png"),
            2,
            1,
            png::ColorType::Rgb,
            &[1, 2, 3, 4, 5, 6],
        );
        write_png(
            &dir.join("b.png"),
            1,
            1,
            png::ColorType::Rgba,
            &[7, 8, 9, 255],
        );
        write_png(&dir.join("c.png"), 1, 1, png::ColorType::Grayscale, &[42]);
        assert_eq!(
            load_image(&dir.join("a.png")).unwrap().data,
            vec![1, 2, 3, 4, 5, 6]
        );
        assert_eq!(load_image(&dir.join("b.png")).unwrap().data, vec![7, 8, 9]);
        assert_eq!(
            load_image(&dir.join("c.png")).unwrap().data,
            vec![42, 42, 42]
        );
        assert_eq!(image_files(std::slice::from_ref(&dir)).unwrap().len(), 3);
        assert!(matches!(
            load_image(&dir.join("missing.png")),
            Err(EnvError::Io { .. })
        ));
        std::fs::write(dir.join("bad.jpg"), b"not a jpeg").unwrap();
        assert!(matches!(
            load_image(&dir.join("bad.jpg")),
            Err(EnvError::Image { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn resize_keeps_a_constant_image_constant() {
        let img = RgbImage {
            width: 3,
            height: 2,
            data: vec![9; 18],
        };
        let r = img.resized(7, 5);
        assert_eq!((r.width, r.height), (7, 5));
        assert!(r.data.iter().all(|v| *v == 9));
    }

    #[test]
    fn procedural_backgrounds_are_seeded_and_move() {
        let mut a = Background::new(&Distractor::Procedural { moving: true }, 16, 16)
            .unwrap()
            .unwrap();
        let mut b = a.clone();
        a.reseed(3);
        b.reseed(3);
        a.new_episode();
        b.new_episode();
        let grab = |bg: &Background| {
            (0..16 * 16)
                .map(|i| bg.pixel(i / 16, i % 16))
                .collect::<Vec<_>>()
        };
        assert_eq!(grab(&a), grab(&b));
        let before = grab(&a);
        a.advance();
        assert_ne!(before, grab(&a));
    }
}
