//! Progress display: a bar with rate and ETA on a terminal; plain start and
//! end lines otherwise, so logs and scripts see what happened.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;

pub struct Progress {
    bar: Option<ProgressBar>,
}

impl Progress {
    pub fn new(total: u64, unit: &str) -> Progress {
        if !std::io::stderr().is_terminal() {
            return Progress { bar: None };
        }
        let bar =
            ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr_with_hz(10));
        let template =
            format!("{{msg:20}} [{{bar:30}}] {{pos}}/{{len}} {unit}  {{per_sec}}  ETA {{eta}}");
        bar.set_style(
            ProgressStyle::with_template(&template)
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        Progress { bar: Some(bar) }
    }

    /// A count without a known end (a folder search).
    pub fn spinner(unit: &str) -> Progress {
        if !std::io::stderr().is_terminal() {
            return Progress { bar: None };
        }
        let bar = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr_with_hz(10));
        let template = format!("{{spinner}} {{msg}} {{pos}} {unit}");
        bar.set_style(
            ProgressStyle::with_template(&template)
                .unwrap_or_else(|_| ProgressStyle::default_spinner()),
        );
        Progress { bar: Some(bar) }
    }

    pub fn set_message(&self, msg: String) {
        // Without a bar the start and end lines already say what is going on.
        if let Some(b) = &self.bar {
            b.set_message(msg);
        }
    }

    pub fn inc(&self, n: u64) {
        if let Some(b) = &self.bar {
            b.inc(n);
        }
    }

    /// A line that stays above the bar.
    pub fn println(&self, line: String) {
        match &self.bar {
            Some(b) => b.println(line),
            None => eprintln!("{line}"),
        }
    }

    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// A training run's events as a bar per epoch and one line per finished
/// epoch: `items` names what the run trains on ("crops", "samples"),
/// `line` says what an epoch's report means for that run.
#[cfg(feature = "train")]
pub fn epoch_events<'a>(
    items: &'static str,
    epochs: usize,
    line: impl Fn(&crate::train::fit::EpochReport) -> String + 'a,
) -> impl FnMut(crate::train::fit::Event<'_>) + 'a {
    use crate::train::fit::Event;
    let mut bar: Option<Progress> = None;
    move |ev| match ev {
        Event::Resumed { epochs_done } => eprintln!("resuming after epoch {epochs_done}"),
        Event::EpochStart {
            epoch,
            batches,
            items: n,
        } => {
            let b = Progress::new(batches, "batches");
            b.set_message(format!("epoch {epoch}/{epochs}"));
            if !std::io::stderr().is_terminal() {
                eprintln!("epoch {epoch}: {n} {items} in {batches} batches");
            }
            bar = Some(b);
        }
        Event::Batch { loss, .. } => {
            if let Some(b) = &bar {
                b.inc(1);
                b.set_message(format!("loss {loss:.5}"));
            }
        }
        Event::EpochEnd(r) => {
            if let Some(b) = bar.take() {
                b.finish();
            }
            eprintln!("epoch {}: {}", r.epoch, line(r));
        }
    }
}
