//! SVT-AV1 keeps process-global state that each encoder's start writes and each encoder's end
//! frees, without a lock: encoders started and closed on several threads at once crashed the
//! test process (SIGSEGV inside `svt_av1_enc_init_handle`, first seen in CI's `lerobot_v3`).
//! `VideoWriter` serialises their start and close. Without that lock this file's tests crashed
//! 6 runs in 20; with it, none in 40.

use data::video::{RgbFrame, VideoCodec, VideoWriter, probe, write_video};

const THREADS: usize = 8;

/// Many encoders started and closed at once on every thread: the racy part, many times over.
/// Each writer gets no frame and is dropped or finished (refused), which once hung SVT-AV1's
/// close forever; it must leave no file.
#[test]
fn av1_encoders_start_and_close_on_many_threads_at_once() {
    let tmp = tempfile::tempdir().unwrap();
    std::thread::scope(|s| {
        for t in 0..THREADS {
            let dir = tmp.path().to_path_buf();
            s.spawn(move || {
                for k in 0..60 {
                    let p = dir.join(format!("open_{t}_{k}.mp4"));
                    let w = VideoWriter::create(&p, VideoCodec::Av1, 64, 64, 30).unwrap();
                    if k % 2 == 0 {
                        drop(w);
                    } else {
                        let e = w.finish().unwrap_err().to_string();
                        assert!(e.contains("no frames"), "{e}");
                    }
                    assert!(!p.exists(), "a writer without frames leaves nothing");
                }
            });
        }
    });
}

/// Whole clips written on every thread at once, each decoding back to its frames.
#[test]
fn av1_clips_written_on_many_threads_at_once_decode_back() {
    let tmp = tempfile::tempdir().unwrap();
    let per = 12;
    std::thread::scope(|s| {
        for t in 0..THREADS {
            let dir = tmp.path().to_path_buf();
            s.spawn(move || {
                for k in 0..per {
                    let frames: Vec<RgbFrame> = (0..2)
                        .map(|i| {
                            let mut f = RgbFrame::new(64, 64);
                            f.data.fill((40 * i + 7 * t + k) as u8);
                            f
                        })
                        .collect();
                    write_video(&dir.join(format!("clip_{t}_{k}.mp4")), VideoCodec::Av1, 30, &frames).unwrap();
                }
            });
        }
    });
    for t in 0..THREADS {
        for k in 0..per {
            let p = tmp.path().join(format!("clip_{t}_{k}.mp4"));
            assert_eq!(probe(&p).unwrap().frames, 2, "{}", p.display());
        }
    }
}
