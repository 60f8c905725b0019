//! `facereel tui`: sessions, clips and labels on the keyboard, the frame in
//! the terminal, the retargeted weights as bars.
//!
//! The parts: `state` (plain data), `update` (events in, state changes and
//! effects out), `view` (draws the state), `data` (the catalog snapshot and
//! the edits), `worker` (decoding and retargeting on another thread). The
//! `Driver` ties them together; the terminal loop in `run` only feeds it
//! keys and the clock, so tests drive the same `Driver` with no terminal.

pub mod data;
pub mod state;
pub mod update;
pub mod view;
pub mod worker;

use anyhow::{anyhow, bail, Context, Result};
use crossterm::event::{self, Event, KeyEventKind};
use image::DynamicImage;
use ratatui::layout::Size;
use ratatui_image::picker::{cap_parser::QueryStdioOptions, Picker, ProtocolType};
use ratatui_image::protocol::{halfblocks::Halfblocks, Protocol};
use ratatui_image::Resize;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, Sender};
use std::time::{Duration, Instant};

use crate::catalog::{current_user, Catalog};
use crate::character::Character;
use state::{App, Picture};
use update::{update, want_picture, Effect, Msg, Why};
pub use worker::TrackModels;
use worker::{Reply, Request};

/// How pictures reach the terminal.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ImageMode {
    /// Ask the terminal: kitty or sixel where it has them, half blocks otherwise.
    Auto,
    /// Unicode half blocks: two pixels per cell, works over any SSH session.
    Halfblocks,
}

/// Where the Models view looks for model files.
pub fn model_dirs() -> Vec<PathBuf> {
    let mut dirs = vec![PathBuf::from("models"), crate::face::models::dir()];
    if let Some(d) = crate::face::landmarks::ShapePredictor::default_path().parent() {
        dirs.push(d.to_path_buf());
    }
    dirs.dedup();
    dirs
}

enum Work {
    /// The real thing: a thread.
    Thread(Sender<Request>, Receiver<Reply>),
    /// Requests served at once, on this thread (tests and benchmarks).
    Inline {
        server: Box<worker::Server>,
        replies: Vec<Reply>,
    },
}

pub struct Driver {
    pub app: App,
    cat: Catalog,
    picker: Picker,
    work: Work,
    who: String,
    /// Messages handled so far: the screen is redrawn when this moves.
    pub changes: u64,
    model_dirs: Vec<PathBuf>,
    track_models: TrackModels,
    /// The key `PANIC_KEY_ENV` names, if set.
    pub panic_key: Option<char>,
}

impl Driver {
    /// Open a catalog for the TUI; `threaded` puts the slow work on a worker thread.
    pub fn open(db: &Path, picker: Picker, threaded: bool) -> Result<Driver> {
        Driver::open_in(db, picker, threaded, model_dirs())
    }

    /// The same, listing the model files of the given folders.
    pub fn open_in(
        db: &Path,
        picker: Picker,
        threaded: bool,
        model_dirs: Vec<PathBuf>,
    ) -> Result<Driver> {
        Driver::open_with(db, picker, threaded, model_dirs, TrackModels::default())
    }

    /// The same, with the models the player's weights come from.
    pub fn open_with(
        db: &Path,
        picker: Picker,
        threaded: bool,
        model_dirs: Vec<PathBuf>,
        track_models: TrackModels,
    ) -> Result<Driver> {
        let cat = Catalog::open(db)?;
        let labels = cat.labels().clone();
        // A catalog made before `init` checked the keys may still hold one.
        labels.check_keys().map_err(|e| {
            anyhow!(
                "{}: {e:#}: `facereel labels set FILE` changes the label set",
                db.display()
            )
        })?;
        let snap = data::load(&cat, &model_dirs)?;
        let app = App::new(labels, snap);
        let work = if threaded {
            let (tx, rx) = worker::spawn(db.to_path_buf(), track_models.clone());
            Work::Thread(tx, rx)
        } else {
            Work::Inline {
                server: Box::default(),
                replies: Vec::new(),
            }
        };
        let d = Driver {
            app,
            cat,
            picker,
            work,
            who: current_user(),
            changes: 0,
            model_dirs,
            track_models,
            panic_key: None,
        };
        Ok(d)
    }

    /// Feed one message through `update` and carry out what it asks for.
    pub fn dispatch(&mut self, msg: Msg) {
        let mut queue = vec![msg];
        while let Some(m) = queue.pop() {
            self.changes += 1;
            for e in update(&mut self.app, m) {
                if let Some(next) = self.effect(e) {
                    queue.push(next);
                }
            }
            queue.extend(self.replies());
        }
    }

    /// After a draw: the picture area may have changed.
    pub fn after_draw(&mut self) {
        let mut fx = Vec::new();
        want_picture(&mut self.app, &mut fx);
        for e in fx {
            if let Some(m) = self.effect(e) {
                self.dispatch(m);
            }
        }
        self.poll_worker();
    }

    /// Take what the worker has finished.
    pub fn poll_worker(&mut self) {
        for m in self.replies() {
            self.dispatch(m);
        }
    }

    /// Reload when another connection (a second TUI, the CLI) has committed.
    pub fn refresh_if_changed(&mut self) {
        match self.cat.data_version() {
            Ok(v) if v != self.app.data.version => self.dispatch_effect(Effect::Refresh),
            _ => {}
        }
    }

    fn dispatch_effect(&mut self, e: Effect) {
        if let Some(m) = self.effect(e) {
            self.dispatch(m);
        }
    }

    fn effect(&mut self, e: Effect) -> Option<Msg> {
        match e {
            Effect::Apply { edit, why } => {
                let done = data::apply(&self.cat, &edit, &self.who)
                    .map(|inverse| (edit.describe(why == Why::Undo), inverse))
                    .map_err(|e| format!("{e:#}"));
                Some(Msg::Edited { done, why })
            }
            Effect::Refresh => Some(match data::load(&self.cat, &self.model_dirs) {
                Ok(mut s) => {
                    // What was found about a file stays while it keeps its size.
                    for m in &mut s.models {
                        if let Some(o) = self
                            .app
                            .data
                            .models
                            .iter()
                            .find(|o| o.path == m.path && o.bytes == m.bytes)
                        {
                            m.sha256 = o.sha256.clone();
                            m.kind = o.kind.clone();
                            m.error = o.error.clone();
                            m.metadata = o.metadata.clone();
                        }
                    }
                    let known = |p: &str| self.app.data.models.iter().any(|o| o.path == p);
                    if s.models.iter().any(|m| !known(&m.path)) {
                        // A new model file: look at it too.
                        self.app.hashes_requested = false;
                    }
                    Msg::Snapshot(Box::new(s))
                }
                Err(e) => Msg::Failed(format!("{e:#}")),
            }),
            Effect::HashModels => {
                let paths = self
                    .app
                    .data
                    .models
                    .iter()
                    .map(|m| m.path.clone())
                    .collect();
                self.request(Request::HashModels(paths));
                None
            }
            Effect::LoadTrack(clip) => {
                self.request(Request::Track(clip));
                None
            }
            Effect::LoadPicture {
                clip,
                idx,
                cells,
                look,
            } => {
                let px = if self.halfblocks() {
                    // Two pixels per cell: the worker scales straight to them.
                    (cells.0 as u32, cells.1 as u32 * 2)
                } else {
                    let fs = self.picker.font_size();
                    (
                        cells.0 as u32 * fs.width as u32,
                        cells.1 as u32 * fs.height as u32,
                    )
                };
                self.request(Request::Picture {
                    clip,
                    idx,
                    cells,
                    px,
                    look,
                });
                None
            }
        }
    }

    fn request(&mut self, r: Request) {
        match &mut self.work {
            Work::Thread(tx, _) => {
                // A dead worker has already reported why.
                let _ = tx.send(r);
            }
            Work::Inline { server, replies } => {
                replies.push(server.reply(&self.cat, r, &self.track_models));
            }
        }
    }

    fn replies(&mut self) -> Vec<Msg> {
        let raw: Vec<Reply> = match &mut self.work {
            Work::Thread(_, rx) => rx.try_iter().collect(),
            Work::Inline { replies, .. } => std::mem::take(replies),
        };
        raw.into_iter().map(|r| self.to_msg(r)).collect()
    }

    fn halfblocks(&self) -> bool {
        self.picker.protocol_type() == ProtocolType::Halfblocks
    }

    /// The picture in the terminal's protocol. Half blocks get it already at
    /// two pixels per cell, so it is encoded without another resize.
    fn protocol(
        &self,
        image: image::RgbImage,
        cells: (u16, u16),
    ) -> Result<Protocol, ratatui_image::errors::Errors> {
        if self.halfblocks() {
            let size = Size::new(image.width() as u16, image.height().div_ceil(2) as u16);
            return Ok(Protocol::Halfblocks(Halfblocks::new(
                DynamicImage::ImageRgb8(image),
                size,
            )?));
        }
        self.picker.new_protocol(
            DynamicImage::ImageRgb8(image),
            Size::new(cells.0, cells.1),
            Resize::Fit(None),
        )
    }

    fn to_msg(&self, r: Reply) -> Msg {
        match r {
            Reply::Track(t) => Msg::Track(t),
            Reply::Picture {
                clip,
                idx,
                cells,
                look,
                image,
            } => match self.protocol(image, cells) {
                Ok(protocol) => Msg::Picture(Picture {
                    clip,
                    idx,
                    cells,
                    look,
                    protocol,
                }),
                Err(e) => Msg::Failed(format!("cannot draw the frame in this terminal: {e}")),
            },
            Reply::Models(m) => Msg::Models(m),
            Reply::Failed(e) => Msg::Failed(e),
        }
    }
}

/// Pick how pictures are drawn: ask the terminal (kitty, sixel, iTerm2) or
/// use half blocks. Must run before the event loop reads stdin.
pub fn picker(mode: ImageMode) -> Picker {
    match mode {
        ImageMode::Halfblocks => Picker::halfblocks(),
        // A terminal that does not answer the query costs this much at startup.
        ImageMode::Auto => match Picker::from_query_stdio_with_options(QueryStdioOptions {
            timeout_ms: 250,
            ..Default::default()
        }) {
            // iTerm2's inline images redraw the whole picture on every
            // change, which flickers over SSH; kitty and sixel do not.
            Ok(p) if p.protocol_type() == ProtocolType::Iterm2 => Picker::halfblocks(),
            Ok(p) => p,
            Err(_) => Picker::halfblocks(),
        },
    }
}

/// Run the TUI in this terminal until the user quits.
pub fn run(
    db: &Path,
    mode: ImageMode,
    models: TrackModels,
    character: Option<&Path>,
) -> Result<i32> {
    if !std::io::stdout().is_terminal() || !std::io::stdin().is_terminal() {
        bail!(
            "`facereel tui` needs a terminal; for scripts use `facereel status --json` \
             and `facereel clips --json`"
        );
    }
    // Fail on a bad catalog, character or model before the screen is taken over.
    drop(Catalog::open(db)?);
    let character = player_character(character, models.l2w.as_deref())?;
    let panic_key = crate::fault::setting(PANIC_KEY_ENV).and_then(|v| v.chars().next());
    let last_panic = catch_panics();
    let mut terminal =
        ratatui::Terminal::new(ratatui::backend::CrosstermBackend::new(std::io::stdout()))
            .context("cannot set up the terminal")?;
    crossterm::terminal::enable_raw_mode().context("cannot set up the terminal")?;
    crossterm::execute!(std::io::stdout(), crossterm::terminal::EnterAlternateScreen)
        .context("cannot set up the terminal")?;
    let picker = picker(mode);
    // The folders of the models given are listed too.
    let mut dirs = model_dirs();
    for p in [&models.blink, &models.special, &models.l2w]
        .into_iter()
        .flatten()
    {
        if let Some(d) = p.parent().filter(|d| !dirs.iter().any(|x| x == d)) {
            dirs.push(d.to_path_buf());
        }
    }
    let res = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        Driver::open_with(db, picker, true, dirs, models).and_then(|mut d| {
            d.app.character = Some(character);
            d.panic_key = panic_key;
            event_loop(&mut terminal, &mut d)
        })
    }));
    ratatui::restore();
    match res {
        Ok(r) => r.map(|_| 0),
        Err(_) => {
            let what = last_panic
                .lock()
                .ok()
                .and_then(|m| m.clone())
                .unwrap_or_else(|| "an unknown internal error".into());
            bail!(
                "the TUI stopped on an internal error ({what}). Every edit made before it is \
                 saved: each is its own transaction. Run `facereel tui` again to go on, and \
                 report the error with the output of `facereel status --json`"
            )
        }
    }
}

/// A test hook (`facereel_core::fault`): the TUI panics on this key, to show that a crash restores
/// the terminal and loses no edit.
pub const PANIC_KEY_ENV: &str = "FACEREEL_TUI_PANIC_KEY";

/// While the TUI owns the terminal a panic must not print over its screen:
/// the hook only keeps the message, which `run` prints once the terminal is
/// restored. A panic on the worker thread is reported by the worker itself.
fn catch_panics() -> std::sync::Arc<std::sync::Mutex<Option<String>>> {
    let slot = std::sync::Arc::new(std::sync::Mutex::new(None));
    let keep = slot.clone();
    std::panic::set_hook(Box::new(move |info| {
        let msg = panic_text(info.payload());
        let at = info
            .location()
            .map(|l| format!(" at {}:{}", l.file(), l.line()))
            .unwrap_or_default();
        if let Ok(mut m) = keep.lock() {
            m.get_or_insert(format!("{msg}{at}"));
        }
    }));
    slot
}

/// The text a panic was raised with.
pub fn panic_text(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic".into())
}

/// The character the player draws: the one given, else the default; an l2w
/// model made for another character is refused, since its weights would pose
/// the wrong face.
pub fn player_character(path: Option<&Path>, l2w: Option<&Path>) -> Result<Character> {
    let c = match path {
        Some(p) => Character::load(p)?,
        None => Character::default_character()?,
    };
    if let Some(m) = l2w {
        let net = crate::models::l2w::Landmarks2Weights::load(m)
            .with_context(|| format!("--l2w-model {}", m.display()))?;
        if let Some(h) = net.character_hash().filter(|h| *h != c.hash()) {
            bail!(
                "--l2w-model {} was trained for another character (hash {}) than {} ({}): \
                 pass the character it was trained for with --character",
                m.display(),
                &h[..h.len().min(12)],
                c.name,
                &c.hash()[..12]
            );
        }
    }
    Ok(c)
}

fn event_loop(terminal: &mut ratatui::DefaultTerminal, d: &mut Driver) -> Result<()> {
    let frame_time = Duration::from_secs_f64(1.0 / 30.0);
    let mut last_check = Instant::now();
    let mut drawn = None;
    loop {
        // Draw only when something changed: redrawing an unchanged screen
        // costs nothing locally but flickers and eats bandwidth over SSH.
        if drawn != Some(d.changes) {
            terminal.draw(|f| view::draw(f, &mut d.app))?;
            drawn = Some(d.changes);
            d.after_draw();
        }
        if d.app.quit {
            return Ok(());
        }
        let playing = d.app.player.as_ref().is_some_and(|p| p.playing);
        let timeout = if playing {
            frame_time
        } else {
            Duration::from_millis(50)
        };
        if event::poll(timeout)? {
            match event::read()? {
                Event::Key(k) if k.kind != KeyEventKind::Release => {
                    if let (Some(p), event::KeyCode::Char(c)) = (d.panic_key, k.code) {
                        if p == c {
                            panic!("{PANIC_KEY_ENV} key {c:?} pressed");
                        }
                    }
                    d.dispatch(Msg::Key(k))
                }
                Event::Resize(..) => {
                    terminal.autoresize()?;
                    drawn = None;
                }
                _ => {}
            }
        }
        if playing {
            d.dispatch(Msg::Tick(Instant::now()));
        }
        d.poll_worker();
        if last_check.elapsed() >= Duration::from_secs(1) {
            d.refresh_if_changed();
            last_check = Instant::now();
        }
    }
}
