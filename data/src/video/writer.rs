//! The MP4 writer: libsvtav1 / libx264 / libx265 through FFmpeg, RGB24 frames in, the file
//! under its name only after `finish`.

use super::{RgbFrame, VideoCodec, init};
use crate::error::{DataError, Result};
use ffmpeg_next as ff;
use std::mem::ManuallyDrop;
use std::path::Path;
use std::sync::{Mutex, MutexGuard};

/// SVT-AV1 (1.4 on Debian 12, and up to 2.x) keeps process-global state that each encoder's
/// start writes and each encoder's end frees (its CPU-topology pointer, the tables it fills at
/// start) without a lock: encoders started and closed on several threads at once crashed the
/// process (SIGSEGV; `data/tests/av1_threads.rs`). Their start (`avcodec_open2`) and their close
/// (`avcodec_free_context`) hold this lock; frames are encoded concurrently as before.
fn svt_lock(codec: VideoCodec) -> Option<MutexGuard<'static, ()>> {
    static SVT: Mutex<()> = Mutex::new(());
    (codec == VideoCodec::Av1).then(|| SVT.lock().unwrap_or_else(|e| e.into_inner()))
}

/// Streaming encoder into an MP4 file; the file appears under its name only after `finish`.
pub struct VideoWriter {
    path: std::path::PathBuf,
    tmp: std::path::PathBuf,
    octx: ff::format::context::Output,
    /// Closed by `Drop` under `svt_lock` when it is an SVT-AV1 encoder.
    enc: ManuallyDrop<ff::encoder::Video>,
    codec: VideoCodec,
    scaler: ff::software::scaling::Context,
    width: u32,
    height: u32,
    next_pts: i64,
    time_base: ff::Rational,
}

impl VideoWriter {
    pub fn create(path: &Path, codec: VideoCodec, width: u32, height: u32, fps: u32) -> Result<VideoWriter> {
        Self::create_with_gop(path, codec, width, height, fps, 30)
    }

    /// `create` with a keyframe every `gop` frames (LeRobot's encoder uses 2: random access by
    /// timestamp then decodes at most one frame ahead).
    pub fn create_with_gop(
        path: &Path,
        codec: VideoCodec,
        width: u32,
        height: u32,
        fps: u32,
        gop: u32,
    ) -> Result<VideoWriter> {
        init();
        crate::atomic::ensure_parent(path)?;
        let tmp = crate::atomic::temp_path(path);
        let err = |e: ff::Error| DataError::video(path, e);
        let mut octx = ff::format::output_as(&tmp, "mp4").map_err(err)?;
        let name = codec.encoder_name();
        let c = ff::encoder::find_by_name(name)
            .ok_or_else(|| DataError::video(path, format!("FFmpeg has no {name} encoder")))?;
        let global = octx.format().flags().contains(ff::format::Flags::GLOBAL_HEADER);
        let mut ost = octx.add_stream(c).map_err(err)?;
        let mut enc = ff::codec::context::Context::new_with_codec(c).encoder().video().map_err(err)?;
        let time_base = ff::Rational::new(1, fps as i32);
        enc.set_width(width);
        enc.set_height(height);
        enc.set_format(ff::format::Pixel::YUV420P);
        enc.set_time_base(time_base);
        enc.set_frame_rate(Some(ff::Rational::new(fps as i32, 1)));
        enc.set_gop(gop);
        enc.set_max_b_frames(0);
        if global {
            enc.set_flags(ff::codec::Flags::GLOBAL_HEADER);
        }
        let mut opts = ff::Dictionary::new();
        match codec {
            VideoCodec::Av1 => {
                opts.set("preset", "12");
                opts.set("crf", "30");
            }
            VideoCodec::H264 => {
                opts.set("preset", "ultrafast");
                opts.set("crf", "18");
            }
            VideoCodec::Hevc => {
                opts.set("preset", "ultrafast");
                opts.set("crf", "20");
                opts.set("x265-params", "log-level=none");
            }
        }
        let enc = {
            let _svt = svt_lock(codec);
            // A failed open frees its context inside the lock too.
            enc.open_as_with(c, opts).map_err(err)?
        };
        ost.set_parameters(&enc);
        octx.write_header().map_err(err)?;
        let scaler = ff::software::scaling::Context::get(
            ff::format::Pixel::RGB24,
            width,
            height,
            ff::format::Pixel::YUV420P,
            width,
            height,
            ff::software::scaling::Flags::BILINEAR,
        )
        .map_err(err)?;
        let enc = ManuallyDrop::new(enc);
        Ok(VideoWriter { path: path.into(), tmp, octx, enc, codec, scaler, width, height, next_pts: 0, time_base })
    }

    fn drain(&mut self) -> Result<()> {
        let mut pkt = ff::Packet::empty();
        let ost_tb = self.octx.stream(0).map(|s| s.time_base()).unwrap_or(self.time_base);
        while self.enc.receive_packet(&mut pkt).is_ok() {
            pkt.set_stream(0);
            pkt.rescale_ts(self.time_base, ost_tb);
            pkt.write_interleaved(&mut self.octx).map_err(|e| DataError::video(&self.path, e))?;
        }
        Ok(())
    }

    /// Bytes written to the file so far (the muxer writes packets as they come).
    pub fn bytes(&self) -> u64 {
        std::fs::metadata(&self.tmp).map(|m| m.len()).unwrap_or(0)
    }

    pub fn push(&mut self, f: &RgbFrame) -> Result<()> {
        if f.width != self.width || f.height != self.height {
            return Err(DataError::video(
                &self.path,
                format!("frame is {}x{}, stream is {}x{}", f.width, f.height, self.width, self.height),
            ));
        }
        let mut rgb = ff::frame::Video::new(ff::format::Pixel::RGB24, self.width, self.height);
        let stride = rgb.stride(0);
        let w3 = self.width as usize * 3;
        for y in 0..self.height as usize {
            rgb.data_mut(0)[y * stride..y * stride + w3].copy_from_slice(&f.data[y * w3..(y + 1) * w3]);
        }
        let mut yuv = ff::frame::Video::empty();
        self.scaler.run(&rgb, &mut yuv).map_err(|e| DataError::video(&self.path, e))?;
        yuv.set_pts(Some(self.next_pts));
        self.next_pts += 1;
        self.enc.send_frame(&yuv).map_err(|e| DataError::video(&self.path, e))?;
        self.drain()
    }

    /// Flush the encoder, write the trailer and move the file into place.
    pub fn finish(mut self) -> Result<()> {
        if self.next_pts == 0 {
            // An empty stream is no video (and SVT-AV1 would wait forever for its packet).
            return Err(DataError::video(&self.path, "no frames were written"));
        }
        self.enc.send_eof().map_err(|e| DataError::video(&self.path, e))?;
        self.drain()?;
        self.octx.write_trailer().map_err(|e| DataError::video(&self.path, e))?;
        std::fs::rename(&self.tmp, &self.path).map_err(|e| DataError::io(&self.path, e))
    }
}

impl Drop for VideoWriter {
    fn drop(&mut self) {
        // A writer dropped without `finish` leaves nothing behind. Its encoder is flushed first:
        // SVT-AV1 closed before its end of stream hangs in its deinit ("deinit called without
        // sending EOS!"), and an end of stream sent before any frame hangs waiting for a packet
        // that never comes; so a writer that got no frame gets one black frame first (its file
        // is removed below). After `finish`, `send_eof` fails at once and nothing is drained.
        if self.next_pts == 0 {
            let _ = self.push(&RgbFrame::new(self.width, self.height));
        }
        if self.enc.send_eof().is_ok() {
            let mut pkt = ff::Packet::empty();
            while self.enc.receive_packet(&mut pkt).is_ok() {}
        }
        {
            let _svt = svt_lock(self.codec);
            // SAFETY: `enc` is dropped here once and never used again.
            unsafe { ManuallyDrop::drop(&mut self.enc) };
        }
        let _ = std::fs::remove_file(&self.tmp);
    }
}

/// Encode a whole clip.
pub fn write_video(path: &Path, codec: VideoCodec, fps: u32, frames: &[RgbFrame]) -> Result<()> {
    let first = frames.first().ok_or_else(|| DataError::video(path, "no frames to write"))?;
    let mut w = VideoWriter::create(path, codec, first.width, first.height, fps)?;
    for f in frames {
        w.push(f)?;
    }
    w.finish()
}
