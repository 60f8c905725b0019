//! Driving the TUI in a benchmark: a 160x48 terminal that encodes every draw
//! to ANSI bytes, as over SSH, and drops them.

use facereel::tui::{view, Driver};
use ratatui::backend::CrosstermBackend;
use ratatui::layout::Rect;
use ratatui::{Terminal, TerminalOptions, Viewport};

/// Counts the bytes a draw would send to the terminal, and drops them.
#[derive(Default)]
pub struct Wire(pub u64);

impl std::io::Write for Wire {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.0 += b.len() as u64;
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

pub type Term = Terminal<CrosstermBackend<Wire>>;

pub fn terminal() -> Term {
    Terminal::with_options(
        CrosstermBackend::new(Wire::default()),
        TerminalOptions {
            viewport: Viewport::Fixed(Rect::new(0, 0, 160, 48)),
        },
    )
    .unwrap()
}

/// A full draw, then a second one with the picture the inline worker made in `after_draw`.
pub fn draw(t: &mut Term, d: &mut Driver) {
    t.draw(|f| view::draw(f, &mut d.app)).unwrap();
    d.after_draw();
    t.draw(|f| view::draw(f, &mut d.app)).unwrap();
}
