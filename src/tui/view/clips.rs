//! Clips: the filtered list of takes with their label, status and trim.

use ratatui::layout::{Constraint, Rect};
use ratatui::style::{Color, Style, Stylize};
use ratatui::widgets::{Block, Cell, Row, Table, TableState};
use ratatui::Frame;

use crate::tui::state::App;

pub fn draw(f: &mut Frame, app: &App, area: Rect) {
    let clips = app.visible_clips();
    // Columns by importance: a narrow terminal drops the least important
    // ones (and the title says so) instead of squeezing every one to nothing.
    const COLS: [(&str, u16, u8); 9] = [
        ("id", 4, 0),
        ("actor", 8, 2),
        ("session", 7, 6),
        ("label", 8, 1),
        ("take", 5, 5),
        ("status", 8, 3),
        ("frames", 9, 4),
        ("faces", 5, 7),
        ("trim", 9, 8),
    ];
    let inner = area.width.saturating_sub(2);
    let mut by_rank: Vec<usize> = (0..COLS.len()).collect();
    by_rank.sort_by_key(|&i| COLS[i].2);
    let mut keep = vec![false; COLS.len()];
    let mut used = 0u16;
    for i in by_rank {
        let w = COLS[i].1 + 1;
        if used + w <= inner || used == 0 {
            used += w;
            keep[i] = true;
        }
    }
    let hidden = keep.iter().filter(|k| !**k).count();
    let header = Row::new(
        COLS.iter()
            .zip(&keep)
            .filter(|(_, k)| **k)
            .map(|((n, _, _), _)| Cell::from(*n)),
    )
    .style(Style::new().bold());
    let rows = clips.iter().map(|c| {
        let label = match c.side {
            Some(s) => format!("{} {}", c.label, s),
            None => c.label.clone(),
        };
        let status_style = match c.status.as_str() {
            "decoded" => Style::new().fg(Color::Green),
            "failed" => Style::new().fg(Color::Red),
            _ => Style::new().fg(Color::Yellow),
        };
        let faces = (100 * c.faces_found)
            .checked_div(c.face_frames)
            .map(|p| format!("{p}%"))
            .unwrap_or_else(|| "-".into());
        let trim = match (c.trim_in, c.trim_out) {
            (None, None) => String::new(),
            (a, b) => format!(
                "{}..{}",
                a.map(|v| v.to_string()).unwrap_or_default(),
                b.map(|v| v.to_string()).unwrap_or_default()
            ),
        };
        let cells = [
            Cell::from(c.id.to_string()),
            Cell::from(c.actor.clone()),
            Cell::from(c.session.clone()),
            Cell::from(label),
            Cell::from(c.take.clone()),
            Cell::from(c.status.clone()).style(status_style),
            Cell::from(format!("{}/{}", c.usable_frames, c.frame_count)),
            Cell::from(faces),
            Cell::from(trim),
        ];
        Row::new(
            cells
                .into_iter()
                .zip(&keep)
                .filter(|(_, k)| **k)
                .map(|(c, _)| c),
        )
    });
    let widths: Vec<Constraint> = COLS
        .iter()
        .zip(&keep)
        .filter(|(_, k)| **k)
        .map(|((_, w, rank), _)| {
            // Names take the room left; figures keep their width.
            if matches!(rank, 1 | 2 | 6) {
                Constraint::Min(*w)
            } else {
                Constraint::Length(*w)
            }
        })
        .collect();
    let filter = if app.filter.is_empty() {
        "all".to_string()
    } else {
        app.filter.describe()
    };
    let kept = app
        .pinned
        .and_then(|id| app.clip(id))
        .filter(|c| !app.filter.matches(c))
        .map(|c| format!(" · clip {} kept: edited, no longer matches", c.id))
        .unwrap_or_default();
    let narrow = if hidden > 0 {
        format!(" · {hidden} columns need a wider terminal")
    } else {
        String::new()
    };
    let title = format!(
        " clips: {} of {} ({filter}){kept}{narrow} ",
        clips.len(),
        app.data.clips.len()
    );
    let mut state = TableState::default().with_selected(Some(app.selected));
    f.render_stateful_widget(
        Table::new(rows, widths)
            .header(header)
            .row_highlight_style(Style::new().reversed())
            .block(Block::bordered().title(title)),
        area,
        &mut state,
    );
    if let Some(c) = app.selected_clip() {
        if let Some(e) = &c.error {
            // The reason a decode failed is what the operator needs next.
            let r = Rect {
                y: area.bottom().saturating_sub(1),
                height: 1,
                x: area.x + 1,
                width: area.width.saturating_sub(2),
            };
            f.render_widget(
                ratatui::widgets::Paragraph::new(format!("clip {}: {e}", c.id)).red(),
                r,
            );
        }
    }
}
