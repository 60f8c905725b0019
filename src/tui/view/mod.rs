//! Drawing the state. Views read `App` and write nothing back except the
//! size of the player's picture area, which the next picture is made for.

mod bars;
mod character;
mod clips;
mod models;
mod overview;
mod player;

pub use bars::{group_of, GROUPS};

use ratatui::layout::{Constraint, Flex, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Clear, List, ListItem, Paragraph, Wrap};
use ratatui::Frame;

use super::state::{App, Popup, PromptKind, View};

/// `a / b` as a gauge takes it: in [0, 1] whatever the counts say, 0 for
/// nothing out of nothing. A gauge given more than 1 panics, and a catalog
/// can hold counts that disagree (a decode committing while it is read).
pub fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 {
        0.0
    } else {
        (a as f64 / b as f64).clamp(0.0, 1.0)
    }
}

/// The first `n` characters of a stored text (a hash, a name): cut on
/// characters, never inside one.
pub fn short(s: &str, n: usize) -> String {
    s.chars().take(n).collect()
}

/// Key hints, most important first: as many whole ones as fit the width,
/// then `?: more` when some were left out.
pub fn hints(items: &[(&str, &str)], width: u16) -> String {
    let mut out = String::new();
    let more = "  ?: more keys";
    for (i, (k, what)) in items.iter().enumerate() {
        let item = format!("{}{k}: {what}", if out.is_empty() { "" } else { "  " });
        let room = if i + 1 < items.len() {
            width as usize - more.chars().count().min(width as usize)
        } else {
            width as usize
        };
        if out.chars().count() + item.chars().count() > room {
            out.push_str(more);
            return short(&out, width as usize);
        }
        out.push_str(&item);
    }
    out
}

pub fn draw(f: &mut Frame, app: &mut App) {
    let [top, main, bottom] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Min(3),
        Constraint::Length(1),
    ])
    .areas(f.area());
    tabs(f, app, top);
    match app.view {
        View::Overview => overview::draw(f, app, main),
        View::Clips => clips::draw(f, app, main),
        View::Player => player::draw(f, app, main),
        View::Models => models::draw(f, app, main),
    }
    status_bar(f, app, bottom);
    if let Some(p) = &app.popup {
        popup(f, app, p);
    }
    if app.help {
        help(f, app);
    }
}

fn tabs(f: &mut Frame, app: &App, area: Rect) {
    let mut spans = vec![Span::styled(" facereel ", Style::new().bold().reversed())];
    for (i, v) in View::ALL.iter().enumerate() {
        let text = format!(" {} {} ", i + 1, v.title());
        spans.push(if *v == app.view {
            Span::styled(text, Style::new().fg(Color::Yellow).bold().underlined())
        } else {
            Span::raw(text)
        });
    }
    spans.push(Span::styled(" ?:help q:quit", Style::new().dim()));
    f.render_widget(Paragraph::new(Line::from(spans)), area);
}

fn status_bar(f: &mut Frame, app: &App, area: Rect) {
    let line = if let Some(p) = &app.prompt {
        let what = match &p.kind {
            PromptKind::Filter { .. } => {
                "filter (words, or actor= session= label= status=; as you type)".to_string()
            }
            PromptKind::Seek => "seek to (12.5, 1:02.5 or #120)".to_string(),
            PromptKind::ExcludeReason { from, to, .. } => {
                format!("why exclude frames {from}..={to}")
            }
        };
        let mut spans = vec![
            Span::styled(format!("{what}: "), Style::new().fg(Color::Cyan)),
            Span::raw(p.text.clone()),
            Span::styled("█", Style::new().add_modifier(Modifier::SLOW_BLINK)),
        ];
        if let Some(n) = &p.note {
            spans.push(Span::styled(
                format!("  {n}"),
                Style::new().fg(Color::Yellow),
            ));
        }
        spans.push(Span::styled("  enter: ok  esc: cancel", Style::new().dim()));
        Line::from(spans)
    } else if let Some(m) = &app.message {
        let style = if m.starts_with("error") {
            Style::new().fg(Color::Red).bold()
        } else {
            Style::new().fg(Color::Green)
        };
        Line::styled(m.clone(), style)
    } else {
        let items: &[(&str, &str)] = match app.view {
            View::Overview => &[("2", "clips"), ("3", "player"), ("r", "reload")],
            View::Clips => &[
                ("enter", "play"),
                ("label keys", "set label"),
                ("j/k", "move"),
                ("/", "filter"),
                ("u/U", "undo/redo"),
                ("a", "actor"),
                ("t", "side"),
                ("esc", "clear filter"),
            ],
            View::Player => &[
                ("space", "play"),
                ("h/l", "step"),
                ("n/N", "next/prev disagreement"),
                ("X", "exclude it"),
                ("[ ]", "trim"),
                ("m x", "exclude range"),
                ("u/U", "undo/redo"),
                ("z", "zoom"),
                ("d", "dots"),
                ("PgDn", "more bars"),
                ("H/L", "1 s"),
                ("esc", "clips"),
            ],
            View::Models => &[("j/k", "model"), ("h/l", "older/newer evaluation run")],
        };
        Line::styled(hints(items, area.width), Style::new().dim())
    };
    f.render_widget(Paragraph::new(line), area);
}

/// A rectangle of at most `w` x `h` in the middle of `area`.
fn centered(area: Rect, w: u16, h: u16) -> Rect {
    let [r] = Layout::horizontal([Constraint::Length(w.min(area.width))])
        .flex(Flex::Center)
        .areas(area);
    let [r] = Layout::vertical([Constraint::Length(h.min(area.height))])
        .flex(Flex::Center)
        .areas(r);
    r
}

fn popup(f: &mut Frame, app: &App, p: &Popup) {
    match p {
        Popup::Side { clip, label } => {
            let r = centered(f.area(), 44, 6);
            f.render_widget(Clear, r);
            f.render_widget(
                Paragraph::new(vec![
                    Line::raw(format!("clip {clip}: {label} — which side?")),
                    Line::raw("h / ←  the actor's left"),
                    Line::raw("l / →  the actor's right"),
                    Line::styled("esc    cancel", Style::new().dim()),
                ])
                .block(Block::bordered().title(" side ")),
                r,
            );
        }
        Popup::Actor { clip, selected } => {
            let h = (app.data.actors.len() as u16 + 3).min(f.area().height.saturating_sub(2));
            let r = centered(f.area(), 36, h);
            f.render_widget(Clear, r);
            let items: Vec<ListItem> = app
                .data
                .actors
                .iter()
                .enumerate()
                .map(|(i, a)| {
                    let style = if i == *selected {
                        Style::new().reversed()
                    } else {
                        Style::new()
                    };
                    ListItem::new(a.clone()).style(style)
                })
                .collect();
            f.render_widget(
                List::new(items).block(
                    Block::bordered()
                        .title(format!(" clip {clip}: actor "))
                        .title_bottom(Line::styled(
                            " j/k  enter: set  esc ",
                            Style::new().add_modifier(Modifier::DIM),
                        )),
                ),
                r,
            );
        }
    }
}

fn help(f: &mut Frame, app: &App) {
    let labels: Vec<String> = app
        .labels
        .labels
        .iter()
        .map(|l| format!("{} {}", l.key, l.name))
        .collect();
    let text = vec![
        Line::styled("Everywhere", Style::new().bold()),
        Line::raw("1-4 / tab  views   r  reload   u  undo   U / ctrl-r  redo   q  quit"),
        Line::raw(format!("labels     {}", labels.join("  "))),
        Line::raw("a  actor   t  flip side (wink)"),
        Line::styled("Clips", Style::new().bold()),
        Line::raw(
            "j/k ↑/↓  move   g/G  first/last   enter  play   /  filter (a new one)   esc  clear",
        ),
        Line::styled("Player", Style::new().bold()),
        Line::raw("space  play/pause     h/l ←/→  step     H/L ⇧←/⇧→  1 s"),
        Line::raw(
            "g/G  first/last   :  seek (12.5, 1:02, #120)   j/k  next/prev clip   esc  clips",
        ),
        Line::raw("[ ]  trim in/out here   T  clear trim"),
        Line::raw("m  mark   x  exclude mark..here (asks why)"),
        Line::raw("n/N  next/prev disagreeing run   X  exclude the disagreeing run"),
        Line::raw("z  zoom to the face   d  landmarks on/off   PgUp/PgDn  scroll the bars"),
        Line::styled("Models", Style::new().bold()),
        Line::raw("j/k  model   h/l  older/newer evaluation run"),
        Line::styled("Timeline", Style::new().bold()),
        Line::raw("█ here   ! disagrees with label   x excluded   · outside trim   _ no face"),
        Line::raw(
            "M mark, cyan: the range x would exclude   (N excluded): disagreeing but not in use",
        ),
        Line::styled("any key closes this", Style::new().dim()),
    ];
    // Lines wrap in a narrow terminal; what still does not fit is counted.
    let w = f.area().width.min(90).saturating_sub(2).max(1) as usize;
    let rows = |l: &Line| l.width().div_ceil(w).max(1);
    let room = f.area().height.saturating_sub(2) as usize;
    let mut text = text;
    if text.iter().map(rows).sum::<usize>() > room && room > 0 {
        let mut used = 1;
        let keep = text
            .iter()
            .take_while(|l| {
                used += rows(l);
                used <= room
            })
            .count();
        let cut = text.len() - keep;
        text.truncate(keep);
        text.push(Line::styled(
            format!("… {cut} more: a larger terminal shows them"),
            Style::new().fg(Color::Yellow),
        ));
    }
    let h = text.iter().map(rows).sum::<usize>() as u16 + 2;
    let r = centered(f.area(), 90, h);
    f.render_widget(Clear, r);
    f.render_widget(
        Paragraph::new(text)
            .wrap(Wrap { trim: false })
            .block(Block::bordered().title(" keys ")),
        r,
    );
}
