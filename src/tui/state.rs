//! Everything the TUI shows, as plain data: no terminal, no database handle.
//! `update` changes it, the views only read it, so both are tested without a
//! terminal.

use std::collections::BTreeMap;
use std::sync::Arc;

use super::data::{Edit, Snapshot};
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

/// Which clips the Clips view lists (`/` edits it as `actor=.. label=..`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Filter {
    pub actor: Option<String>,
    pub session: Option<String>,
    pub label: Option<String>,
    pub status: Option<String>,
}

impl Filter {
    pub fn matches(&self, c: &Clip) -> bool {
        let ok = |want: &Option<String>, have: &str| want.as_deref().is_none_or(|w| w == have);
        ok(&self.actor, &c.actor)
            && ok(&self.session, &c.session)
            && ok(&self.label, &c.label)
            && ok(&self.status, &c.status)
    }

    pub fn is_empty(&self) -> bool {
        *self == Filter::default()
    }

    /// `actor=ann label=open` -> a filter; an empty text clears it.
    pub fn parse(text: &str) -> Result<Filter, String> {
        let mut f = Filter::default();
        for tok in text.split_whitespace() {
            let (k, v) = tok
                .split_once('=')
                .ok_or_else(|| format!("{tok:?}: write key=value, e.g. label=open"))?;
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
        parts.join(" ")
    }
}

/// A line of text being typed at the bottom of the screen.
#[derive(Clone, Debug, PartialEq)]
pub struct Prompt {
    pub kind: PromptKind,
    pub text: String,
}

#[derive(Clone, Debug, PartialEq)]
pub enum PromptKind {
    Filter,
    /// Seek the player: seconds, m:ss, or #frame.
    Seek,
    /// The reason for excluding frames `from..=to` of a clip.
    ExcludeReason {
        clip: i64,
        from: u32,
        to: u32,
    },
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
}

/// The picture on screen: which frame it is, ready for the terminal.
pub struct Picture {
    pub clip: i64,
    pub idx: u32,
    /// Cells the picture was made for; a different area asks for a new one.
    pub cells: (u16, u16),
    pub protocol: ratatui_image::protocol::Protocol,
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
    pub requested: Option<(i64, u32, (u16, u16))>,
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
        }
    }
}

/// A model file, for the Models view.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelEntry {
    pub name: String,
    pub kind: String,
    pub path: String,
    pub bytes: u64,
    pub sha256: Option<String>,
    /// Why the file cannot be used as its kind, once it has been looked at.
    pub error: Option<String>,
    /// Its metadata, one `key: value` line each (classifiers).
    pub metadata: Vec<String>,
}

/// What looking at a model file found (off the UI thread).
#[derive(Clone, Debug, PartialEq)]
pub struct ModelFacts {
    pub path: String,
    pub sha256: String,
    pub kind: Option<String>,
    pub error: Option<String>,
    pub metadata: Vec<String>,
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
    /// Inverse edits, the last on top.
    pub undo: Vec<(String, Edit)>,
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

/// How far a prediction may be from the label's target before the frame is
/// marked as disagreeing (targets are 0, 0.5 or 1: half the range).
pub const DISAGREE: f32 = 0.5;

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
            .filter(|c| self.filter.matches(c))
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

    /// The label targets of a clip (outputs with a target, not "don't care").
    pub fn targets(&self, c: &Clip) -> BTreeMap<String, f32> {
        self.labels
            .targets(&c.label, c.side)
            .map(|t| {
                t.into_iter()
                    .filter_map(|(k, v)| match v {
                        Target::Value(x) => Some((k, x as f32)),
                        Target::DontCare(_) => None,
                    })
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Per frame of the player's clip: does a prediction disagree with its label?
    pub fn disagreements(&self) -> Vec<bool> {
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
            .map(|f| {
                targets.iter().any(|(out, t)| {
                    output_weight(out, &f.raw).is_some_and(|w| (w - t).abs() > DISAGREE)
                })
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
