//! Events in, state changes and effects out. `update` never touches the
//! terminal or the database: it says what must be done (`Effect`), the event
//! loop does it and reports back with another `Msg`.

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use std::sync::Arc;
use std::time::Instant;

use super::data::{Edit, Snapshot};
use super::state::{App, Filter, Look, Player, Popup, Prompt, PromptKind, Review, Track, View};
use crate::labels::Side;

pub enum Msg {
    Key(KeyEvent),
    /// The clock, for playback.
    Tick(Instant),
    /// A fresh snapshot of the catalog.
    Snapshot(Box<Snapshot>),
    /// An edit went in: what it did and the edit that undoes it.
    Edited {
        done: Result<(String, Edit), String>,
        why: Why,
    },
    /// The worker computed the weights of a clip.
    Track(Arc<Track>),
    /// The worker has the picture of a frame ready.
    Picture(super::state::Picture),
    /// What the worker found about the model files.
    Models(Vec<super::state::ModelFacts>),
    /// Something the worker could not do.
    Failed(String),
}

#[derive(Debug, PartialEq)]
pub enum Effect {
    Apply {
        edit: Edit,
        why: Why,
    },
    Refresh,
    /// Compute the weights of every frame of a clip.
    LoadTrack(i64),
    /// Decode and draw a frame for an area of `cells` (columns, rows).
    LoadPicture {
        clip: i64,
        idx: u32,
        cells: (u16, u16),
        look: Look,
    },
    /// SHA-256 of the model files.
    HashModels,
}

/// Why an edit is applied: the user's own, or an undo or redo of one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Why {
    New,
    Undo,
    Redo,
}

/// Seconds of clip per big step (H / L).
const BIG_STEP: u32 = 30;

pub fn update(app: &mut App, msg: Msg) -> Vec<Effect> {
    let mut fx = Vec::new();
    match msg {
        Msg::Key(k) => key(app, k, &mut fx),
        Msg::Tick(now) => tick(app, now),
        Msg::Snapshot(s) => {
            let keep = app.selected_clip().map(|c| c.id);
            app.data = *s;
            let vis = app.visible_clips();
            app.selected = keep
                .and_then(|id| vis.iter().position(|c| c.id == id))
                .unwrap_or(app.selected.min(vis.len().saturating_sub(1)));
        }
        Msg::Edited { done, why } => match done {
            Ok((text, inverse)) => {
                app.message = Some(match why {
                    Why::New => {
                        if !app.filter.is_empty() {
                            app.pinned = Some(inverse.clip());
                        }
                        app.redo.clear();
                        app.undo.push((text.clone(), inverse));
                        text
                    }
                    Why::Undo => {
                        app.redo.push((text.clone(), inverse));
                        format!("undone: {text}")
                    }
                    Why::Redo => {
                        app.undo.push((text.clone(), inverse));
                        format!("redone: {text}")
                    }
                });
                fx.push(Effect::Refresh);
            }
            Err(e) => app.message = Some(format!("error: {e}")),
        },
        Msg::Track(t) => {
            if let Some(p) = app.player.as_mut().filter(|p| p.clip == t.clip) {
                p.track = Some(t);
            }
        }
        Msg::Picture(pic) => {
            if let Some(p) = app.player.as_mut().filter(|p| p.clip == pic.clip) {
                p.picture = Some(pic);
            }
        }
        Msg::Models(facts) => {
            for f in facts {
                if let Some(m) = app.data.models.iter_mut().find(|m| m.path == f.path) {
                    m.sha256 = Some(f.sha256);
                    if let Some(k) = f.kind {
                        m.kind = k;
                    }
                    m.error = f.error;
                    m.metadata = f.metadata;
                }
            }
        }
        Msg::Failed(e) => app.message = Some(format!("error: {e}")),
    }
    want_picture(app, &mut fx);
    if app.view == View::Models && !app.hashes_requested {
        // Hashing the models (the landmark model alone is 100 MB) waits
        // until someone looks at them.
        app.hashes_requested = true;
        fx.push(Effect::HashModels);
    }
    fx
}

/// Ask for the current frame's picture when the one on screen is another.
pub fn want_picture(app: &mut App, fx: &mut Vec<Effect>) {
    if app.view != View::Player {
        return;
    }
    let cells = app.picture_cells;
    let look = app.look;
    let Some(p) = app.player.as_mut() else {
        return;
    };
    if cells.0 == 0 || cells.1 == 0 {
        return;
    }
    let want = (p.clip, p.frame, cells, look);
    let shown = p
        .picture
        .as_ref()
        .map(|pic| (pic.clip, pic.idx, pic.cells, pic.look));
    if shown != Some(want) && p.requested != Some(want) {
        p.requested = Some(want);
        fx.push(Effect::LoadPicture {
            clip: p.clip,
            idx: p.frame,
            cells,
            look,
        });
    }
}

fn tick(app: &mut App, now: Instant) {
    let len = app.player_len();
    let Some(p) = app.player.as_mut() else {
        return;
    };
    if !p.playing {
        return;
    }
    let (start, t0) = *p.play_origin.get_or_insert((p.frame, now));
    // Frames follow the clock, not the ticks: a slow draw skips frames
    // instead of slowing the clip down.
    let due = start + (now.saturating_duration_since(t0).as_secs_f64() * 30.0) as u32;
    if due + 1 >= len {
        p.frame = len.saturating_sub(1);
        p.playing = false;
        p.play_origin = None;
    } else {
        p.frame = due;
    }
}

fn key(app: &mut App, k: KeyEvent, fx: &mut Vec<Effect>) {
    if k.modifiers.contains(KeyModifiers::CONTROL) && k.code == KeyCode::Char('c') {
        app.quit = true;
        return;
    }
    if app.prompt.is_some() {
        return prompt_key(app, k, fx);
    }
    if app.popup.is_some() {
        return popup_key(app, k, fx);
    }
    if app.help {
        // Any key closes the help; it does nothing else.
        app.help = false;
        return;
    }
    app.message = None;
    match k.code {
        KeyCode::Char('q') => app.quit = true,
        KeyCode::Char('?') => app.help = true,
        KeyCode::Char('1') => app.view = View::Overview,
        KeyCode::Char('2') => app.view = View::Clips,
        KeyCode::Char('3') => open_player(app, fx),
        KeyCode::Char('4') => app.view = View::Models,
        KeyCode::Tab => {
            let i = View::ALL.iter().position(|v| *v == app.view).unwrap_or(0);
            match View::ALL[(i + 1) % View::ALL.len()] {
                View::Player => open_player(app, fx),
                v => app.view = v,
            }
        }
        KeyCode::BackTab => {
            let i = View::ALL.iter().position(|v| *v == app.view).unwrap_or(0);
            match View::ALL[(i + View::ALL.len() - 1) % View::ALL.len()] {
                View::Player => open_player(app, fx),
                v => app.view = v,
            }
        }
        KeyCode::Char('r') if !k.modifiers.contains(KeyModifiers::CONTROL) => {
            fx.push(Effect::Refresh);
            app.message = Some("reloaded".into());
        }
        KeyCode::Char('u') => match app.undo.pop() {
            Some((_, edit)) => fx.push(Effect::Apply {
                edit,
                why: Why::Undo,
            }),
            None => app.message = Some("nothing to undo".into()),
        },
        KeyCode::Char('U') => redo(app, fx),
        KeyCode::Char('r') if k.modifiers.contains(KeyModifiers::CONTROL) => redo(app, fx),
        _ => match app.view {
            View::Overview => unknown_key(app, k),
            View::Clips => clips_key(app, k, fx),
            View::Player => player_key(app, k, fx),
            View::Models => models_key(app, k),
        },
    }
}

fn redo(app: &mut App, fx: &mut Vec<Effect>) {
    match app.redo.pop() {
        Some((_, edit)) => fx.push(Effect::Apply {
            edit,
            why: Why::Redo,
        }),
        None => app.message = Some("nothing to redo".into()),
    }
}

/// Say that a key does nothing here, so a typo is not mistaken for an edit.
fn unknown_key(app: &mut App, k: KeyEvent) {
    let name = match k.code {
        KeyCode::Char(c) if c.is_control() => return,
        KeyCode::Char(c) => format!("{c:?}"),
        KeyCode::Enter => "enter".into(),
        KeyCode::Esc => "esc".into(),
        KeyCode::Backspace => "backspace".into(),
        KeyCode::Delete => "delete".into(),
        KeyCode::Insert => "insert".into(),
        KeyCode::F(n) => format!("F{n}"),
        _ => return,
    };
    app.message = Some(format!(
        "{name} does nothing in {}: ? lists the keys",
        app.view.title()
    ));
}

/// Keys that edit the current clip, in the Clips view and the Player alike.
fn edit_key(app: &mut App, c: char, fx: &mut Vec<Effect>) -> bool {
    let Some(clip) = app.current_clip().cloned() else {
        return false;
    };
    if let Some(label) = app.labels.labels.iter().find(|l| l.key == c.to_string()) {
        if label.sided {
            app.popup = Some(Popup::Side {
                clip: clip.id,
                label: label.name.clone(),
            });
        } else {
            fx.push(Effect::Apply {
                edit: Edit::Label {
                    clip: clip.id,
                    label: label.name.clone(),
                    side: None,
                },
                why: Why::New,
            });
        }
        return true;
    }
    match c {
        't' => match clip.side {
            Some(s) => fx.push(Effect::Apply {
                edit: Edit::Label {
                    clip: clip.id,
                    label: clip.label.clone(),
                    side: Some(match s {
                        Side::Left => Side::Right,
                        Side::Right => Side::Left,
                    }),
                },
                why: Why::New,
            }),
            None => app.message = Some(format!("{} has no side", clip.label)),
        },
        'a' => {
            let selected = app
                .data
                .actors
                .iter()
                .position(|a| *a == clip.actor)
                .unwrap_or(0);
            app.popup = Some(Popup::Actor {
                clip: clip.id,
                selected,
            });
        }
        _ => return false,
    }
    true
}

fn clips_key(app: &mut App, k: KeyEvent, fx: &mut Vec<Effect>) {
    let n = app.visible_clips().len();
    match k.code {
        KeyCode::Down | KeyCode::Char('j') => app.selected = (app.selected + 1).min(n.max(1) - 1),
        KeyCode::Up | KeyCode::Char('k') => app.selected = app.selected.saturating_sub(1),
        KeyCode::PageDown => app.selected = (app.selected + 10).min(n.max(1) - 1),
        KeyCode::PageUp => app.selected = app.selected.saturating_sub(10),
        KeyCode::Home | KeyCode::Char('g') => app.selected = 0,
        KeyCode::End | KeyCode::Char('G') => app.selected = n.saturating_sub(1),
        KeyCode::Enter => open_player(app, fx),
        KeyCode::Char('/') => {
            // A new filter starts afresh and applies as it is typed; Esc
            // brings the old one back.
            app.prompt = Some(Prompt::new(PromptKind::Filter {
                before: app.filter.clone(),
            }));
            set_filter(app, Filter::default());
        }
        KeyCode::Esc => set_filter(app, Filter::default()),
        KeyCode::Char(c) => {
            if !edit_key(app, c, fx) {
                unknown_key(app, k);
            }
        }
        _ => unknown_key(app, k),
    }
}

/// Change the Clips filter, keeping the selected clip selected when it is
/// still listed.
fn set_filter(app: &mut App, f: Filter) {
    let keep = app.selected_clip().map(|c| c.id);
    app.filter = f;
    app.pinned = None;
    let vis = app.visible_clips();
    app.selected = keep
        .and_then(|id| vis.iter().position(|c| c.id == id))
        .unwrap_or(0);
}

fn models_key(app: &mut App, k: KeyEvent) {
    let n = app.data.models.len();
    let runs = app.model_runs().len();
    match k.code {
        KeyCode::Down | KeyCode::Char('j') => {
            app.model_selected = (app.model_selected + 1).min(n.max(1) - 1);
            app.run_selected = 0;
        }
        KeyCode::Up | KeyCode::Char('k') => {
            app.model_selected = app.model_selected.saturating_sub(1);
            app.run_selected = 0;
        }
        // Older and newer evaluation runs of the model.
        KeyCode::Right | KeyCode::Char('l') => {
            app.run_selected = (app.run_selected + 1).min(runs.max(1) - 1)
        }
        KeyCode::Left | KeyCode::Char('h') => app.run_selected = app.run_selected.saturating_sub(1),
        _ => unknown_key(app, k),
    }
}

/// Open the selected clip in the player (or go back to the one open).
fn open_player(app: &mut App, fx: &mut Vec<Effect>) {
    let Some(c) = app.selected_clip() else {
        app.message = Some("no clip to play: import and decode some first".into());
        return;
    };
    if c.status != "decoded" {
        app.message = Some(format!(
            "clip {} is {}: decode it first (`facereel decode {}`)",
            c.id, c.status, c.id
        ));
        return;
    }
    let id = c.id;
    app.view = View::Player;
    if app.player.as_ref().is_some_and(|p| p.clip == id) {
        return;
    }
    app.player = Some(Player::new(id));
    fx.push(Effect::LoadTrack(id));
}

fn player_key(app: &mut App, k: KeyEvent, fx: &mut Vec<Effect>) {
    let len = app.player_len();
    let review = app.review();
    let Some(clip) = app.player.as_ref().map(|p| p.clip) else {
        return;
    };
    let last = len.saturating_sub(1);
    let shift = k.modifiers.contains(KeyModifiers::SHIFT);
    let Some(p) = app.player.as_mut() else {
        return;
    };
    let seek = |p: &mut Player, to: u32| {
        p.frame = to.min(last);
        p.play_origin = None;
    };
    match k.code {
        KeyCode::Char(' ') => {
            p.playing = !p.playing;
            p.play_origin = None;
            if p.playing && p.frame >= last {
                p.frame = 0;
            }
        }
        KeyCode::Esc => {
            p.playing = false;
            p.play_origin = None;
            app.view = View::Clips;
        }
        KeyCode::Left if shift => seek(p, p.frame.saturating_sub(BIG_STEP)),
        KeyCode::Right if shift => seek(p, p.frame + BIG_STEP),
        KeyCode::Left | KeyCode::Char('h') => seek(p, p.frame.saturating_sub(1)),
        KeyCode::Right | KeyCode::Char('l') => seek(p, p.frame + 1),
        KeyCode::Char('H') => seek(p, p.frame.saturating_sub(BIG_STEP)),
        KeyCode::Char('L') => seek(p, p.frame + BIG_STEP),
        KeyCode::Home | KeyCode::Char('g') => seek(p, 0),
        KeyCode::End | KeyCode::Char('G') => seek(p, last),
        KeyCode::PageDown => p.bars_scroll += 1,
        KeyCode::PageUp => p.bars_scroll = p.bars_scroll.saturating_sub(1),
        KeyCode::Char('n') => match next_run(&review, p.frame) {
            Some(i) => seek(p, i),
            None => app.message = Some("no disagreeing run after this one".into()),
        },
        KeyCode::Char('N') => match prev_run(&review, p.frame) {
            Some(i) => seek(p, i),
            None => app.message = Some("no disagreeing run before this one".into()),
        },
        KeyCode::Char('z') => {
            app.look.zoom = !app.look.zoom;
            app.message = Some(if app.look.zoom {
                "z: the face (z again: the whole frame)".into()
            } else {
                "z: the whole frame".into()
            });
        }
        KeyCode::Char('d') => {
            app.look.dots = !app.look.dots;
            app.message = Some(if app.look.dots {
                "d: landmarks drawn".into()
            } else {
                "d: landmarks hidden".into()
            });
        }
        KeyCode::Char('j') | KeyCode::Down => switch_clip(app, 1, fx),
        KeyCode::Char('k') | KeyCode::Up => switch_clip(app, -1, fx),
        KeyCode::Char(':') => app.prompt = Some(Prompt::new(PromptKind::Seek)),
        KeyCode::Char('[') | KeyCode::Char(']') => {
            let at = p.frame;
            let Some(c) = app.clip(clip) else { return };
            let (trim_in, trim_out) = if k.code == KeyCode::Char('[') {
                if let Some(o) = c.trim_out.filter(|&o| o < at) {
                    app.message = Some(format!(
                        "frame {at} is after the out point {o}: trim not changed \
                         (set ] later first, or T clears the trim)"
                    ));
                    return;
                }
                (Some(at), c.trim_out)
            } else {
                if let Some(i) = c.trim_in.filter(|&i| i > at) {
                    app.message = Some(format!(
                        "frame {at} is before the in point {i}: trim not changed \
                         (set [ earlier first, or T clears the trim)"
                    ));
                    return;
                }
                (c.trim_in, Some(at))
            };
            fx.push(Effect::Apply {
                edit: Edit::Trim {
                    clip,
                    trim_in,
                    trim_out,
                },
                why: Why::New,
            });
        }
        KeyCode::Char('T') => fx.push(Effect::Apply {
            edit: Edit::Trim {
                clip,
                trim_in: None,
                trim_out: None,
            },
            why: Why::New,
        }),
        KeyCode::Char('m') => {
            p.mark = Some(p.frame);
            app.message = Some(format!(
                "marked frame {}: move, then x excludes mark..here",
                p.frame
            ));
        }
        KeyCode::Char('x') => {
            let (a, b) = match p.mark.take() {
                Some(m) => (m.min(p.frame), m.max(p.frame)),
                None => (p.frame, p.frame),
            };
            app.prompt = Some(Prompt::new(PromptKind::ExcludeReason {
                clip,
                from: a,
                to: b,
            }));
        }
        KeyCode::Char('X') => {
            let i = p.frame as usize;
            if review.get(i) != Some(&Review::Disagrees) {
                app.message = Some(
                    "this frame is not a disagreeing one in use: nothing to exclude (n finds one)"
                        .into(),
                );
                return;
            }
            let (a, b) = run_around(&review, i);
            let label = app.clip(clip).map(|c| c.label.clone()).unwrap_or_default();
            fx.push(Effect::Apply {
                edit: Edit::Exclude {
                    clip,
                    from: a as u32,
                    to: b as u32,
                    reason: format!("prediction disagrees with label {label}"),
                },
                why: Why::New,
            });
        }
        KeyCode::Char(c) => {
            if !edit_key(app, c, fx) {
                unknown_key(app, k);
            }
        }
        _ => unknown_key(app, k),
    }
}

/// The run of disagreeing frames around frame `i` (a blink), first and last.
pub fn run_around(review: &[Review], i: usize) -> (usize, usize) {
    let dis = |j: usize| review.get(j) == Some(&Review::Disagrees);
    let mut a = i;
    while a > 0 && dis(a - 1) {
        a -= 1;
    }
    let mut b = i;
    while dis(b + 1) {
        b += 1;
    }
    (a, b)
}

/// The first frame of the next disagreeing run after the one `at` is in.
pub fn next_run(review: &[Review], at: u32) -> Option<u32> {
    let dis = |j: usize| review.get(j) == Some(&Review::Disagrees);
    let mut i = at as usize;
    while dis(i) {
        i += 1;
    }
    (i..review.len()).find(|&j| dis(j)).map(|j| j as u32)
}

/// The first frame of the disagreeing run before the one `at` is in.
pub fn prev_run(review: &[Review], at: u32) -> Option<u32> {
    let dis = |j: usize| review.get(j) == Some(&Review::Disagrees);
    let mut i = (at as usize).min(review.len());
    // Out of the run `at` is in, to its start and one before.
    while i > 0 && dis(i) && dis(i - 1) {
        i -= 1;
    }
    let j = (0..i).rev().find(|&j| dis(j))?;
    Some(run_around(review, j).0 as u32)
}

/// The next (or previous) decoded clip of the filtered list, in the player.
fn switch_clip(app: &mut App, step: i64, fx: &mut Vec<Effect>) {
    let vis = app.visible_clips();
    let Some(cur) = app
        .player
        .as_ref()
        .and_then(|p| vis.iter().position(|c| c.id == p.clip))
    else {
        return;
    };
    let mut i = cur as i64 + step;
    while i >= 0 && (i as usize) < vis.len() {
        if vis[i as usize].status == "decoded" {
            app.selected = i as usize;
            open_player(app, fx);
            return;
        }
        i += step;
    }
    app.message = Some("no other decoded clip that way".into());
}

fn popup_key(app: &mut App, k: KeyEvent, fx: &mut Vec<Effect>) {
    let Some(popup) = app.popup.clone() else {
        return;
    };
    match popup {
        Popup::Side { clip, label } => {
            let side = match k.code {
                KeyCode::Left | KeyCode::Char('h') => Some(Side::Left),
                KeyCode::Right | KeyCode::Char('l') => Some(Side::Right),
                KeyCode::Esc => {
                    app.popup = None;
                    return;
                }
                _ => None,
            };
            if let Some(side) = side {
                app.popup = None;
                fx.push(Effect::Apply {
                    edit: Edit::Label {
                        clip,
                        label,
                        side: Some(side),
                    },
                    why: Why::New,
                });
            }
        }
        Popup::Actor { clip, selected } => {
            let n = app.data.actors.len();
            match k.code {
                KeyCode::Down | KeyCode::Char('j') => {
                    app.popup = Some(Popup::Actor {
                        clip,
                        selected: (selected + 1).min(n.max(1) - 1),
                    })
                }
                KeyCode::Up | KeyCode::Char('k') => {
                    app.popup = Some(Popup::Actor {
                        clip,
                        selected: selected.saturating_sub(1),
                    })
                }
                KeyCode::Enter => {
                    app.popup = None;
                    if let Some(actor) = app.data.actors.get(selected) {
                        fx.push(Effect::Apply {
                            edit: Edit::Actor {
                                clip,
                                actor: actor.clone(),
                            },
                            why: Why::New,
                        });
                    }
                }
                KeyCode::Esc => app.popup = None,
                _ => {}
            }
        }
    }
}

fn prompt_key(app: &mut App, k: KeyEvent, fx: &mut Vec<Effect>) {
    let Some(prompt) = app.prompt.as_mut() else {
        return;
    };
    match k.code {
        KeyCode::Esc => {
            if let Some(Prompt {
                kind: PromptKind::Filter { before },
                ..
            }) = app.prompt.take()
            {
                set_filter(app, before);
            }
            app.prompt = None;
            return;
        }
        KeyCode::Backspace => {
            prompt.text.pop();
        }
        KeyCode::Char(c) if !c.is_control() => prompt.text.push(c),
        KeyCode::Enter => {
            let Some(Prompt { kind, text, .. }) = app.prompt.take() else {
                return;
            };
            return submit(app, kind, text.trim(), fx);
        }
        _ => return,
    }
    // The filter follows the typing; a half-typed key (`colo`) is left
    // as it was until it parses.
    if let Some(Prompt {
        kind: PromptKind::Filter { .. },
        text,
        note,
    }) = app.prompt.as_mut()
    {
        match Filter::parse(text) {
            Ok(f) => {
                *note = None;
                set_filter(app, f);
            }
            Err(e) => *note = Some(e),
        }
    }
}

fn submit(app: &mut App, kind: PromptKind, text: &str, fx: &mut Vec<Effect>) {
    match kind {
        PromptKind::Filter { before } => match Filter::parse(text) {
            Ok(f) => set_filter(app, f),
            Err(e) => {
                set_filter(app, before);
                app.message = Some(format!("error: {e}"));
            }
        },
        PromptKind::Seek => match parse_seek(text) {
            Ok(to) => {
                let last = app.player_len().saturating_sub(1);
                if let Some(p) = app.player.as_mut() {
                    p.frame = to.min(last);
                    p.play_origin = None;
                }
            }
            Err(e) => app.message = Some(format!("error: {e}")),
        },
        PromptKind::ExcludeReason { clip, from, to } => {
            if text.is_empty() {
                // The reason is what a reader of the data set has later:
                // none is not stored in its place.
                app.prompt = Some(Prompt {
                    kind: PromptKind::ExcludeReason { clip, from, to },
                    text: String::new(),
                    note: Some("a reason is needed (esc cancels)".into()),
                });
                return;
            }
            fx.push(Effect::Apply {
                edit: Edit::Exclude {
                    clip,
                    from,
                    to,
                    reason: text.to_string(),
                },
                why: Why::New,
            });
        }
    }
}

/// `12.5` or `1:02.5` (seconds of the clip) or `#120` (a frame) -> frame index.
pub fn parse_seek(text: &str) -> Result<u32, String> {
    let bad = || format!("{text:?}: give seconds (12.5), m:ss (1:02.5) or a frame (#120)");
    if let Some(f) = text.strip_prefix('#') {
        return f.parse().map_err(|_| bad());
    }
    let secs = match text.split_once(':') {
        Some((m, s)) => {
            let m: f64 = m.parse().map_err(|_| bad())?;
            let s: f64 = s.parse().map_err(|_| bad())?;
            m * 60.0 + s
        }
        None => text.parse().map_err(|_| bad())?,
    };
    if !(secs.is_finite() && secs >= 0.0) {
        return Err(bad());
    }
    Ok((secs * 30.0 + 1e-6).floor() as u32)
}
