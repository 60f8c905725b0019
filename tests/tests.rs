//! The `facereel` crate's integration tests, in one binary (as ripgrep
//! arranges its own): one module per area, with the shared fixtures in
//! `common`.
//!
//! Two tiers, by where a test's input comes from:
//!
//! - `synthetic::` builds its input itself (clips made with the `ffmpeg`
//!   CLI, SQLite files, glTF files, the checkout's own sources); a test there
//!   that reads real footage says so in its name (`real_footage_...`);
//! - `real::` runs on the real footage and photos `scripts/setup.sh` fetches.
//!
//! `cargo test --test tests -- synthetic:: --skip real_footage` runs the
//! fast tier, `cargo test --test tests -- real:: real_footage` the other;
//! `scripts/test.sh` runs both (docs/testing.md).

mod common;

mod synthetic {
    mod catalog_cli;
    mod character_import;
    mod decode_parity;
    mod kill_and_concurrency;
    mod layering;
    mod reliability;
    mod reliability_models;
    mod synth;
}

mod real {
    mod export;
    mod eyes;
    mod face_models;
    mod face_stage;
    mod l2w;
    mod landmarks_parity;
    mod retarget;
    mod train;
    mod tui;
}
