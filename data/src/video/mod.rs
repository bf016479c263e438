//! Colour video decode/encode through FFmpeg (`ffmpeg-next`, Debian's libav* with libdav1d for
//! AV1 decode, libsvtav1/libx264/libx265 for encode). Frames are RGB24.
//!
//! Access is sequential (AV1 seeks cost a decode from the previous keyframe): `read_frames`
//! decodes once and keeps only the requested indices.

use crate::error::{DataError, Result};
use ffmpeg_next as ff;
use std::path::Path;
use std::sync::Once;

/// An RGB24 frame, row-major, 3 bytes a pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbFrame {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl RgbFrame {
    /// Nearest-neighbour enlargement by an integer factor (video encoders need ≥ 64 px).
    pub fn upscaled(&self, s: u32) -> RgbFrame {
        if s <= 1 {
            return self.clone();
        }
        let mut o = RgbFrame::new(self.width * s, self.height * s);
        for y in 0..o.height {
            for x in 0..o.width {
                let (i, j) = (((y * o.width + x) * 3) as usize, (((y / s) * self.width + x / s) * 3) as usize);
                o.data[i..i + 3].copy_from_slice(&self.data[j..j + 3]);
            }
        }
        o
    }
    pub fn new(width: u32, height: u32) -> Self {
        RgbFrame { width, height, data: vec![0; (width * height * 3) as usize] }
    }
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = ((y * self.width + x) * 3) as usize;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VideoCodec {
    /// The AgiBot-World release codec (libsvtav1).
    Av1,
    H264,
    /// The AgiBot-DigitalWorld release codec (libx265).
    Hevc,
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VideoInfo {
    pub width: u32,
    pub height: u32,
    pub frames: usize,
    pub codec: String,
}

/// Whether the video libraries may talk: only when `RUST_LOG` asks for debug or trace.
pub fn library_logs_verbose() -> bool {
    std::env::var("RUST_LOG").map(|v| v.contains("debug") || v.contains("trace")).unwrap_or(false)
}

/// SVT-AV1 prints banners (`Svt[info]: …`) straight to stderr at every encoder start, with its
/// level read from `SVT_LOG`: errors only, unless `RUST_LOG` asks for debug (or `SVT_LOG` is set).
///
/// # Safety
/// It sets an environment variable: call it at the start of `main`, before any other thread
/// exists.
pub unsafe fn quiet_encoder_logs() {
    if std::env::var_os("SVT_LOG").is_none() {
        let level = if library_logs_verbose() { "4" } else { "1" };
        // SAFETY: the caller guarantees that no other thread reads or writes the environment.
        unsafe { std::env::set_var("SVT_LOG", level) };
    }
}

fn init() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let _ = ff::init();
        ff::log::set_level(if library_logs_verbose() { ff::log::Level::Debug } else { ff::log::Level::Fatal });
    });
}

/// What a command will decode or encode, checked once at its start: a missing codec is one
/// message naming the FFmpeg library and the Debian package, not a failure mid-episode.
pub fn check_codecs(decode_av1: bool, encode: &[VideoCodec]) -> Result<()> {
    init();
    let has_dec = |n: &str| ff::decoder::find_by_name(n).is_some();
    let has_enc = |n: &str| ff::encoder::find_by_name(n).is_some();
    codec_report(decode_av1, encode, &has_dec, &has_enc)
}

fn codec_report(
    decode_av1: bool,
    encode: &[VideoCodec],
    has_dec: &dyn Fn(&str) -> bool,
    has_enc: &dyn Fn(&str) -> bool,
) -> Result<()> {
    let mut missing = vec![];
    if decode_av1 && !has_dec("libdav1d") {
        missing.push("the libdav1d AV1 decoder (Debian: libdav1d6)");
    }
    for c in encode {
        if !has_enc(c.encoder_name()) {
            missing.push(match c {
                VideoCodec::Av1 => "the libsvtav1 AV1 encoder (Debian: libsvtav1enc1)",
                VideoCodec::H264 => "the libx264 H.264 encoder (Debian: libx264-164)",
                VideoCodec::Hevc => "the libx265 HEVC encoder (Debian: libx265-199)",
            });
        }
    }
    if missing.is_empty() {
        return Ok(());
    }
    let msg = format!(
        "this FFmpeg lacks {}: install an FFmpeg built with it (Debian/Ubuntu: `bash scripts/deps.sh` \
         installs libavcodec-dev, whose libavcodec links all four)",
        missing.join(", ")
    );
    Err(DataError::video(Path::new("libavcodec"), msg))
}

impl VideoCodec {
    /// FFmpeg's name of the encoder used for this codec.
    pub fn encoder_name(self) -> &'static str {
        match self {
            VideoCodec::Av1 => "libsvtav1",
            VideoCodec::H264 => "libx264",
            VideoCodec::Hevc => "libx265",
        }
    }
}

fn open_input(path: &Path) -> Result<ff::format::context::Input> {
    init();
    if !path.exists() {
        return Err(DataError::io(path, std::io::Error::new(std::io::ErrorKind::NotFound, "no such file")));
    }
    ff::format::input(path).map_err(|e| DataError::video(path, format!("cannot open (corrupt or not a video?): {e}")))
}

/// Width, height, codec and frame count. The count comes from demuxing packets (no decode), so
/// it is exact even when the container header lacks `nb_frames`.
pub fn probe(path: &Path) -> Result<VideoInfo> {
    let mut ictx = open_input(path)?;
    let (index, width, height, codec) = {
        let s = ictx.streams().best(ff::media::Type::Video).ok_or_else(|| DataError::video(path, "no video stream"))?;
        let dec = ff::codec::context::Context::from_parameters(s.parameters())
            .and_then(|c| c.decoder().video())
            .map_err(|e| DataError::video(path, e))?;
        let codec = dec.codec().map(|c| c.name().to_string()).unwrap_or_else(|| format!("{:?}", s.parameters().id()));
        (s.index(), dec.width(), dec.height(), codec)
    };
    let frames = ictx.packets().filter(|(s, _)| s.index() == index).count();
    Ok(VideoInfo { width, height, frames, codec })
}

/// Decode the whole stream sequentially, calling `f(i, frame)` for every frame; `f` returns
/// `false` to stop early.
pub fn decode_each(path: &Path, mut f: impl FnMut(usize, RgbFrame) -> bool) -> Result<usize> {
    let mut ictx = open_input(path)?;
    let s = ictx.streams().best(ff::media::Type::Video).ok_or_else(|| DataError::video(path, "no video stream"))?;
    let index = s.index();
    let mut dec = ff::codec::context::Context::from_parameters(s.parameters())
        .and_then(|c| c.decoder().video())
        .map_err(|e| DataError::video(path, e))?;
    let mut scaler = ff::software::scaling::Context::get(
        dec.format(),
        dec.width(),
        dec.height(),
        ff::format::Pixel::RGB24,
        dec.width(),
        dec.height(),
        ff::software::scaling::Flags::BILINEAR,
    )
    .map_err(|e| DataError::video(path, e))?;
    let mut n = 0usize;
    let mut stop = false;
    let mut drain = |dec: &mut ff::decoder::Video, n: &mut usize, stop: &mut bool| -> Result<()> {
        let mut decoded = ff::frame::Video::empty();
        while !*stop && dec.receive_frame(&mut decoded).is_ok() {
            let mut rgb = ff::frame::Video::empty();
            scaler.run(&decoded, &mut rgb).map_err(|e| DataError::video(path, e))?;
            let (w, h) = (rgb.width(), rgb.height());
            let stride = rgb.stride(0);
            let mut out = RgbFrame::new(w, h);
            for y in 0..h as usize {
                out.data[y * w as usize * 3..(y + 1) * w as usize * 3]
                    .copy_from_slice(&rgb.data(0)[y * stride..y * stride + w as usize * 3]);
            }
            if !f(*n, out) {
                *stop = true;
            }
            *n += 1;
        }
        Ok(())
    };
    for (st, packet) in ictx.packets() {
        if st.index() != index {
            continue;
        }
        dec.send_packet(&packet).map_err(|e| DataError::video(path, format!("decode error at frame {n}: {e}")))?;
        drain(&mut dec, &mut n, &mut stop)?;
        if stop {
            return Ok(n);
        }
    }
    dec.send_eof().map_err(|e| DataError::video(path, e))?;
    drain(&mut dec, &mut n, &mut stop)?;
    Ok(n)
}

/// Decode only `indices` (any order, duplicates allowed), in one sequential pass.
pub fn read_frames(path: &Path, indices: &[usize]) -> Result<Vec<RgbFrame>> {
    let last = match indices.iter().max() {
        Some(&m) => m,
        None => return Ok(vec![]),
    };
    let mut got: std::collections::HashMap<usize, RgbFrame> = Default::default();
    let n = decode_each(path, |i, fr| {
        if indices.contains(&i) {
            got.insert(i, fr);
        }
        i < last
    })?;
    indices
        .iter()
        .map(|i| {
            got.get(i)
                .cloned()
                .ok_or_else(|| DataError::video(path, format!("frame {i} requested but the stream has {n} frames")))
        })
        .collect()
}

mod writer;
pub use writer::{VideoWriter, write_video};

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(i: usize) -> RgbFrame {
        let mut f = RgbFrame::new(64, 64);
        for y in 0..64u32 {
            for x in 0..64u32 {
                let p = ((y * 64 + x) * 3) as usize;
                f.data[p] = (x * 4) as u8;
                f.data[p + 1] = (y * 3) as u8;
                f.data[p + 2] = (i * 20) as u8;
            }
        }
        f
    }

    #[test]
    fn encode_decode_each_codec() {
        let dir = tempfile::tempdir().unwrap();
        let frames: Vec<RgbFrame> = (0..6).map(frame).collect();
        for codec in [VideoCodec::Av1, VideoCodec::H264, VideoCodec::Hevc] {
            let p = dir.path().join(format!("{codec:?}.mp4"));
            write_video(&p, codec, 30, &frames).unwrap();
            let info = probe(&p).unwrap();
            assert_eq!((info.width, info.height, info.frames), (64, 64, 6), "{codec:?}");
            let got = read_frames(&p, &[4, 1]).unwrap();
            for (g, want) in got.iter().zip([&frames[4], &frames[1]]) {
                let mean_err: f64 =
                    g.data.iter().zip(&want.data).map(|(a, b)| (*a as f64 - *b as f64).abs()).sum::<f64>()
                        / g.data.len() as f64;
                assert!(mean_err < 6.0, "{codec:?} mean abs error {mean_err}");
            }
        }
    }

    #[test]
    fn unreadable_video_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("head_color.mp4");
        std::fs::write(&p, b"this is not an mp4 file at all").unwrap();
        let e = probe(&p).unwrap_err().to_string();
        assert!(e.contains("head_color.mp4"), "{e}");
    }

    #[test]
    fn missing_codecs_are_named_with_their_package_at_start() {
        check_codecs(true, &[VideoCodec::Av1, VideoCodec::H264, VideoCodec::Hevc])
            .expect("this machine's FFmpeg has every codec the project uses");
        let no_svt = |n: &str| n != "libsvtav1";
        let yes = |_: &str| true;
        let e = codec_report(true, &[VideoCodec::H264, VideoCodec::Av1], &yes, &no_svt).unwrap_err().to_string();
        assert!(e.contains("libsvtav1") && e.contains("libsvtav1enc1") && !e.contains("libx264-164"), "{e}");
        let e = codec_report(true, &[], &|n: &str| n != "libdav1d", &yes).unwrap_err().to_string();
        assert!(e.contains("libdav1d6"), "{e}");
        assert!(codec_report(false, &[], &|_: &str| false, &|_: &str| false).is_ok(), "nothing needed, nothing asked");
    }
}
