//! A decode killed with SIGKILL leaves its clip pending with no frames and is
//! redone by the next decode; several processes writing one catalog at once
//! all succeed and lose nothing. Synthetic clips.

use crate::common;

use common::*;
use std::io::{BufRead, BufReader};
use std::process::Stdio;
use std::time::{Duration, Instant};

#[test]
fn kill_9_during_decode_leaves_clip_pending_and_resume_redoes_it() {
    let env = Env::new();
    let p = long_clip(&env);
    env.import_take(p.to_str().unwrap(), "ana", "open");
    let mut child = env
        .cmd(&["decode", "--no-faces"])
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    loop {
        let line = lines
            .next()
            .expect("decode ended before it started")
            .unwrap();
        if line.contains("started") {
            break;
        }
    }
    std::thread::sleep(Duration::from_millis(400));
    assert!(
        child.try_wait().unwrap().is_none(),
        "decode finished before the kill; the clip is too short"
    );
    // SAFETY: sending a signal to our own child process.
    unsafe { libc::kill(child.id() as i32, libc::SIGKILL) };
    let status = child.wait().unwrap();
    assert!(!status.success());

    let clips = env.json(&["clips"]);
    assert_eq!(clips[0]["status"], "pending");
    assert_eq!(clips[0]["frame_count"], 0);
    assert_eq!(
        env.json(&["frames", "1", "--limit", "10"])
            .as_array()
            .unwrap()
            .len(),
        0
    );

    let out = env.json(&["decode", "--no-faces"]);
    assert_eq!(out["ok"][0]["frames"], 1800);
    let clips = env.json(&["clips"]);
    assert_eq!(clips[0]["status"], "decoded");
    assert_eq!(clips[0]["frame_count"], 1800);
}

#[test]
fn concurrent_writers_both_succeed_and_lose_nothing() {
    let env = Env::new();
    let p = long_clip(&env);
    let q = env.path("short.mp4");
    synthetic(&q, "30", 2.0, "96x64");
    env.import_take(p.to_str().unwrap(), "ana", "open");
    env.import_take(q.to_str().unwrap(), "bo", "closed");
    let started = Instant::now();
    let decode = env
        .cmd(&["decode", "1", "--no-faces"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let writers: Vec<_> = (0..2)
        .map(|w| {
            let db = env.db();
            std::thread::spawn(move || {
                for i in 0..15 {
                    let name = format!("w{w}_{i}");
                    let o = std::process::Command::new(BIN)
                        .args(["actor", "add", &name])
                        .env("FACEREEL_DB", &db)
                        .output()
                        .unwrap();
                    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
                    let label = if i % 2 == 0 { "partial" } else { "closed" };
                    let o = std::process::Command::new(BIN)
                        .args(["label", "2", label])
                        .env("FACEREEL_DB", &db)
                        .output()
                        .unwrap();
                    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
                }
            })
        })
        .collect();
    for w in writers {
        w.join().unwrap();
    }
    let writes_done = started.elapsed();
    let out = decode.wait_with_output().unwrap();
    assert!(out.status.success());
    let actors = env.json(&["actor", "list"]);
    assert_eq!(actors.as_array().unwrap().len(), 2 + 30);
    let clips = env.json(&["clips"]);
    assert_eq!(clips[0]["frame_count"], 1800);
    // The label edits of the other clip all landed in the audit trail.
    let audit = env.json(&["audit", "--clip", "2", "--limit", "100"]);
    let labels = audit
        .as_array()
        .unwrap()
        .iter()
        .filter(|a| a["field"] == "label")
        .count();
    assert!(labels >= 2, "label changes recorded: {labels}");
    assert!(writes_done < Duration::from_secs(60));
}
