//! Video recording through ffmpeg.

mod common;

use common::*;
use doggy_hal::{Actuation, CameraHal, RobotHal};
use doggy_mujoco::{MujocoBackend, MujocoConfig};
use doggy_mujoco_render::{CameraConfig, SimCamera, VideoError, VideoOptions, VideoRecorder};

fn have_ffmpeg() -> bool {
    std::process::Command::new("ffmpeg")
        .arg("-version")
        .output()
        .is_ok()
}

#[test]
fn missing_ffmpeg_is_a_clear_error() {
    let opts = VideoOptions {
        ffmpeg: "/nonexistent/ffmpeg".into(),
        ..VideoOptions::default()
    };
    let e = VideoRecorder::for_frames(std::path::Path::new("/tmp/x.mp4"), &opts).unwrap_err();
    assert!(matches!(e, VideoError::FfmpegMissing(_)), "{e}");
    assert!(e.to_string().contains("install ffmpeg"));
    let e = VideoRecorder::create(
        std::path::Path::new("/tmp/x.mp4"),
        641,
        480,
        &VideoOptions::default(),
    );
    assert!(matches!(e, Err(VideoError::Invalid(_))));
}

#[test]
fn records_a_playable_video_of_the_go2_camera() {
    if !have_ffmpeg() {
        eprintln!("SKIPPED: ffmpeg not installed (Debian package ffmpeg)");
        return;
    }
    let path = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("doggy_go2.mp4");
    let mut sim = MujocoBackend::open(&MujocoConfig::default(), 3).unwrap();
    let mut cam = SimCamera::for_backend(&sim, &CameraConfig::default(), 3).unwrap();
    let mut rec = VideoRecorder::for_frames(&path, &VideoOptions::default()).unwrap();
    let mut frame = new_frame();
    for _ in 0..15 {
        for _ in 0..16 {
            sim.apply(Actuation::Torque(&[0.0; 12])).unwrap();
            sim.advance(2_000_000).unwrap();
        }
        cam.capture(&mut frame).unwrap();
        rec.write_frame(&frame).unwrap();
    }
    assert!(rec.write_bgr(&[0; 5]).is_err(), "wrong-size frame accepted");
    assert_eq!(rec.finish().unwrap(), 15);
    println!("video saved to {}", path.display());
    let out = std::process::Command::new("ffprobe")
        .args(["-v", "error", "-count_frames", "-select_streams", "v:0"])
        .args([
            "-show_entries",
            "stream=nb_read_frames,width,height",
            "-of",
            "csv=p=0",
        ])
        .arg(&path)
        .output()
        .unwrap();
    let info = String::from_utf8_lossy(&out.stdout);
    println!("ffprobe: {info}");
    assert_eq!(info.trim(), "640,480,15");
}

#[test]
fn unwritable_path_reports_ffmpegs_message() {
    if !have_ffmpeg() {
        eprintln!("SKIPPED: ffmpeg not installed");
        return;
    }
    let mut rec = VideoRecorder::for_frames(
        std::path::Path::new("/nonexistent_dir/x.mp4"),
        &VideoOptions::default(),
    )
    .unwrap();
    let mut frame = new_frame();
    frame.header.width = 640;
    frame.header.height = 480;
    let mut failed = false;
    for _ in 0..50 {
        if rec.write_frame(&frame).is_err() {
            failed = true;
            break;
        }
    }
    let finished = rec.finish();
    assert!(
        failed || finished.is_err(),
        "writing to a missing directory succeeded"
    );
}
