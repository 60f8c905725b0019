//! Everything the TUI shows, as plain data: no terminal, no database handle.
//! `update` changes it, the views only read it, so both are tested without a
//! terminal.

use std::collections::BTreeMap;
use std::sync::Arc;

use super::data::{Edit, Snapshot};
pub use super::data::{ModelEntry, ModelFacts};
use crate::catalog::Clip;
use crate::character::Character;
use crate::labels::{LabelSet, Target};
use crate::retarget::runtime::FrameWeights;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum View {
    Overview,
    Clips,
    Player,
    Models,
}

impl View {
    pub const ALL: [View; 4] = [View::Overview, View::Clips, View::Player, View::Models];

    pub fn title(self) -> &'static str {
        match self {
            View::Overview => "Overview",
            View::Clips => "Clips",
            View::Player => "Player",
            View::Models => "Models",
        }
    }
}

/// Which clips the Clips view lists (`/` edits it as `actor=an label=op`).
/// Every value matches as a case-insensitive substring (a prefix included);
/// a bare word matches any of the clip's id, actor, session, label, take or
/// status.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Filter {
    pub actor: Option<String>,
    pub session: Option<String>,
    pub label: Option<String>,
    pub status: Option<String>,
    pub words: Vec<String>,
}

fn contains_ci(have: &str, want: &str) -> bool {
    have.to_lowercase().contains(&want.to_lowercase())
}

impl Filter {
    pub fn matches(&self, c: &Clip) -> bool {
        let ok = |want: &Option<String>, have: &str| {
            want.as_deref().is_none_or(|w| contains_ci(have, w))
        };
        let label = match c.side {
            Some(s) => format!("{} {s}", c.label),
            None => c.label.clone(),
        };
        ok(&self.actor, &c.actor)
            && ok(&self.session, &c.session)
            && ok(&self.label, &label)
            && ok(&self.status, &c.status)
            && self.words.iter().all(|w| {
                [
                    c.id.to_string().as_str(),
                    &c.actor,
                    &c.session,
                    &label,
                    &c.take,
                    &c.status,
                ]
                .iter()
                .any(|h| contains_ci(h, w))
            })
    }

    pub fn is_empty(&self) -> bool {
        *self == Filter::default()
    }

    /// `actor=ann label=op ana` -> a filter; an empty text clears it.
    pub fn parse(text: &str) -> Result<Filter, String> {
        let mut f = Filter::default();
        for tok in text.split_whitespace() {
            let Some((k, v)) = tok.split_once('=') else {
                f.words.push(tok.to_string());
                continue;
            };
            let v = Some(v.to_string());
            match k {
                "actor" => f.actor = v,
                "session" => f.session = v,
                "label" => f.label = v,
                "status" => f.status = v,
                _ => return Err(format!("{k:?}: filter by actor, session, label or status")),
            }
        }
        Ok(f)
    }

    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        for (k, v) in [
            ("actor", &self.actor),
            ("session", &self.session),
            ("label", &self.label),
            ("status", &self.status),
        ] {
            if let Some(v) = v {
                parts.push(format!("{k}={v}"));
            }
        }
        parts.extend(self.words.iter().cloned());
        parts.join(" ")
    }
}

/// A line of text being typed at the bottom of the screen.
#[derive(Clone, Debug, PartialEq)]
pub struct Prompt {
    pub kind: PromptKind,
    pub text: String,
    /// Said beside the prompt (why it asks again).
    pub note: Option<String>,
}

impl Prompt {
    pub fn new(kind: PromptKind) -> Prompt {
        Prompt {
            kind,
            text: String::new(),
            note: None,
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub enum PromptKind {
    /// The clip filter, applied as it is typed; Esc goes back to `before`.
    Filter { before: Filter },
    /// Seek the player: seconds, m:ss, or #frame.
    Seek,
    /// The reason for excluding frames `from..=to` of a clip.
    ExcludeReason { clip: i64, from: u32, to: u32 },
}

/// A small chooser over the main view.
#[derive(Clone, Debug, PartialEq)]
pub enum Popup {
    /// Which side a sided label (wink) has: the actor's own left or right.
    Side { clip: i64, label: String },
    /// Which actor the clip belongs to.
    Actor { clip: i64, selected: usize },
}

/// The retargeted weights of every frame of a clip, computed once when the
/// player opens it (calibration and smoothing run from the clip's start).
#[derive(Clone, Debug, PartialEq)]
pub struct Track {
    pub clip: i64,
    pub frames: Vec<FrameWeights>,
    /// Whose neutral the expression weights are measured from (with an
    /// l2w model), in words.
    pub neutral: Option<String>,
    /// Per frame, the eyes' downward-look evidence (the larger eye's, 0-1).
    pub look: Vec<f32>,
    /// How the clip's blink was made: the model's agreement with the eyelid
    /// geometry and its share, as `retarget`'s summary says it.
    pub eyes: String,
}

/// The picture on screen: which frame it is, ready for the terminal.
pub struct Picture {
    pub clip: i64,
    pub idx: u32,
    /// Cells the picture was made for; a different area asks for a new one.
    pub cells: (u16, u16),
    pub look: Look,
    pub protocol: ratatui_image::protocol::Protocol,
}

/// How the player draws the frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Look {
    /// The face's region of the frame (`z`) instead of the whole frame.
    pub zoom: bool,
    /// The landmarks, iris centres and face box drawn over it (`d`).
    pub dots: bool,
}

impl Default for Look {
    fn default() -> Look {
        Look {
            zoom: false,
            dots: true,
        }
    }
}

pub struct Player {
    pub clip: i64,
    pub frame: u32,
    pub playing: bool,
    /// Frame and time where playback (re)started, to keep 30 fps against the clock.
    pub play_origin: Option<(u32, std::time::Instant)>,
    /// Start of a range to exclude (`m`), ended at the current frame by `x`.
    pub mark: Option<u32>,
    pub track: Option<Arc<Track>>,
    pub picture: Option<Picture>,
    /// The last picture asked of the worker, so it is asked once.
    pub requested: Option<(i64, u32, (u16, u16), Look)>,
    /// The first bar row shown, when the bars do not fit (PgUp / PgDn).
    pub bars_scroll: usize,
}

impl Player {
    pub fn new(clip: i64) -> Player {
        Player {
            clip,
            frame: 0,
            playing: false,
            play_origin: None,
            mark: None,
            track: None,
            picture: None,
            requested: None,
            bars_scroll: 0,
        }
    }
}

pub struct App {
    pub view: View,
    pub help: bool,
    pub labels: LabelSet,
    pub data: Snapshot,
    pub filter: Filter,
    /// Index into the filtered clip list.
    pub selected: usize,
    pub model_selected: usize,
    /// Which of the selected model's evaluation runs is shown (0 = newest).
    pub run_selected: usize,
    pub player: Option<Player>,
    pub prompt: Option<Prompt>,
    pub popup: Option<Popup>,
    /// Inverse edits, the last on top: what the edit did, and what undoes it.
    pub undo: Vec<(String, Edit)>,
    /// Edits undone, the last on top, for redo; a new edit empties it.
    pub redo: Vec<(String, Edit)>,
    /// A clip edited under a filter stays listed (and selected) until the
    /// filter changes, so the next key does not land on another clip.
    pub pinned: Option<i64>,
    pub look: Look,
    /// One line for the status bar (what just happened, or an error).
    pub message: Option<String>,
    /// Cells available for the player's picture, as last drawn.
    pub picture_cells: (u16, u16),
    /// Blendshape names in display order (ARKit's).
    pub blendshapes: Vec<String>,
    /// The character the player poses with each frame's weights.
    pub character: Option<Character>,
    pub hashes_requested: bool,
    pub quit: bool,
}

pub use crate::labels::RESERVED_KEYS;

/// What the disagreement review makes of one frame of the player's clip.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Review {
    Agrees,
    /// A prediction is further from its label's target than the tolerance.
    Disagrees,
    /// It would disagree, but the frame is excluded or outside the trim:
    /// no longer the operator's business.
    SetAside,
}

/// A label target with the tolerance the review allows it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aim {
    pub target: f32,
    pub tolerance: f32,
}

impl Aim {
    pub fn agrees(&self, w: f32) -> bool {
        (w - self.target).abs() <= self.tolerance + 1e-6
    }
}

/// Counts of the review over a clip.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReviewCounts {
    pub disagree: usize,
    pub set_aside: usize,
}

pub fn review_counts(r: &[Review]) -> ReviewCounts {
    ReviewCounts {
        disagree: r.iter().filter(|x| **x == Review::Disagrees).count(),
        set_aside: r.iter().filter(|x| **x == Review::SetAside).count(),
    }
}

/// The weight that stands for a label-set output.
pub fn output_weight(output: &str, w: &BTreeMap<String, f32>) -> Option<f32> {
    match output {
        "blink_left" => w.get("eyeBlinkLeft").copied(),
        "blink_right" => w.get("eyeBlinkRight").copied(),
        "puff" => w.get("cheekPuff").copied(),
        "sneer" => match (w.get("noseSneerLeft"), w.get("noseSneerRight")) {
            (Some(a), Some(b)) => Some(a.max(*b)),
            (a, b) => a.or(b).copied(),
        },
        _ => None,
    }
}

/// The blendshape a label-set output is drawn against.
pub fn output_for_weight(name: &str) -> Option<&'static str> {
    match name {
        "eyeBlinkLeft" => Some("blink_left"),
        "eyeBlinkRight" => Some("blink_right"),
        "cheekPuff" => Some("puff"),
        "noseSneerLeft" | "noseSneerRight" => Some("sneer"),
        _ => None,
    }
}

impl App {
    pub fn new(labels: LabelSet, data: Snapshot) -> App {
        App {
            view: View::Overview,
            help: false,
            labels,
            data,
            filter: Filter::default(),
            selected: 0,
            model_selected: 0,
            run_selected: 0,
            player: None,
            prompt: None,
            popup: None,
            undo: Vec::new(),
            redo: Vec::new(),
            pinned: None,
            look: Look::default(),
            message: None,
            picture_cells: (0, 0),
            blendshapes: crate::retarget::BlendshapeSet::arkit52()
                .map(|s| s.blendshapes)
                .unwrap_or_default(),
            character: Character::default_character().ok(),
            hashes_requested: false,
            quit: false,
        }
    }

    /// The clips the Clips view lists, in catalog order.
    pub fn visible_clips(&self) -> Vec<&Clip> {
        self.data
            .clips
            .iter()
            .filter(|c| self.filter.matches(c) || self.pinned == Some(c.id))
            .collect()
    }

    pub fn selected_clip(&self) -> Option<&Clip> {
        self.visible_clips().get(self.selected).copied()
    }

    pub fn clip(&self, id: i64) -> Option<&Clip> {
        self.data.clips.iter().find(|c| c.id == id)
    }

    /// The clip edits apply to: the player's in the Player, else the selected one.
    pub fn current_clip(&self) -> Option<&Clip> {
        match (&self.view, &self.player) {
            (View::Player, Some(p)) => self.clip(p.clip),
            _ => self.selected_clip(),
        }
    }

    /// The label targets of a clip (outputs with a target, not "don't
    /// care"), each with its tolerance.
    pub fn targets(&self, c: &Clip) -> BTreeMap<String, Aim> {
        self.labels
            .targets(&c.label, c.side)
            .map(|t| {
                t.into_iter()
                    .filter_map(|(k, v)| match v {
                        Target::Value(x) => Some((
                            k,
                            Aim {
                                target: x as f32,
                                tolerance: self.labels.tolerance(&c.label, x) as f32,
                            },
                        )),
                        Target::DontCare(_) => None,
                    })
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Is frame `i` of the clip used: inside its trim and in no exclusion?
    pub fn usable(&self, c: &Clip, i: u32) -> bool {
        c.trim_in.is_none_or(|t| i >= t)
            && c.trim_out.is_none_or(|t| i <= t)
            && !self
                .data
                .exclusions_of(c.id)
                .any(|e| (e.from..=e.to).contains(&i))
    }

    /// Per frame of the player's clip: does a prediction disagree with its
    /// label, and is the frame still in use?
    pub fn review(&self) -> Vec<Review> {
        let Some(p) = &self.player else {
            return Vec::new();
        };
        let (Some(track), Some(c)) = (&p.track, self.clip(p.clip)) else {
            return Vec::new();
        };
        let targets = self.targets(c);
        track
            .frames
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let off = f.face
                    && targets.iter().any(|(out, aim)| {
                        output_weight(out, &f.raw).is_some_and(|w| !aim.agrees(w))
                    });
                match (off, self.usable(c, i as u32)) {
                    (false, _) => Review::Agrees,
                    (true, true) => Review::Disagrees,
                    (true, false) => Review::SetAside,
                }
            })
            .collect()
    }

    /// The evaluation runs of the selected model, newest first.
    pub fn model_runs(&self) -> Vec<&crate::catalog::EvalRun> {
        let Some(m) = self.data.models.get(self.model_selected) else {
            return Vec::new();
        };
        self.data
            .evals
            .iter()
            .filter(|r| match &m.sha256 {
                Some(h) => r.model_sha256 == *h,
                None => r.model_path == m.path,
            })
            .collect()
    }

    /// Frame count of the player's clip.
    pub fn player_len(&self) -> u32 {
        self.player
            .as_ref()
            .and_then(|p| self.clip(p.clip))
            .map(|c| c.frame_count)
            .unwrap_or(0)
    }
}
