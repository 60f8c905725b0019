//! Getting footage into the catalog: importing files as labelled clips, and
//! decoding clips to 30 fps frame rows. These join the media stage to the
//! catalog; the CLI and the TUI both call them.

pub mod decode;
pub mod import;
pub mod relink;

pub use decode::{decode_clip, frame_image, refresh_faces, DecodeOutcome};
pub use import::{
    collect_files, import_file, media_matches, verify_media, ImportOutcome, ImportPlan,
    ImportRequest, Pattern, Walk, WalkOptions,
};
pub use relink::{lost_files, relink, Relink, Relinked};
