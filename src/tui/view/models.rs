//! Models: the model files the tool runs, and for a classifier its
//! evaluation runs: per-output metrics, the confusion matrix of clip label x
//! predicted state, and the per-actor results.

use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Style, Stylize};
use ratatui::text::Line;
use ratatui::widgets::{Block, Cell, Paragraph, Row, Table, TableState};
use ratatui::Frame;
use serde_json::Value;

use crate::catalog::EvalRun;
use crate::tui::state::App;

pub fn draw(f: &mut Frame, app: &App, area: Rect) {
    let models = &app.data.models;
    let list_h = (models.len() as u16 + 3).min(area.height / 3).max(3);
    let [list, detail] =
        Layout::vertical([Constraint::Length(list_h), Constraint::Min(2)]).areas(area);
    let rows = models.iter().map(|m| {
        let style = if m.error.is_some() {
            Style::new().fg(Color::Red)
        } else {
            Style::new()
        };
        Row::new(vec![
            Cell::from(m.name.clone()),
            Cell::from(m.kind.clone()),
            Cell::from(format!("{:.1} MB", m.bytes as f64 / 1e6)),
            Cell::from(
                m.sha256
                    .as_deref()
                    .map(|h| super::short(h, 12))
                    .unwrap_or_else(|| "hashing…".into()),
            ),
            Cell::from(
                app.data
                    .evals
                    .iter()
                    .filter(|r| m.sha256.as_deref() == Some(r.model_sha256.as_str()))
                    .count()
                    .to_string(),
            ),
        ])
        .style(style)
    });
    let mut state = TableState::default().with_selected(Some(app.model_selected));
    f.render_stateful_widget(
        Table::new(
            rows,
            [
                Constraint::Min(20),
                Constraint::Length(16),
                Constraint::Length(9),
                Constraint::Length(12),
                Constraint::Length(5),
            ],
        )
        .header(Row::new(["model", "kind", "size", "sha256", "evals"]).style(Style::new().bold()))
        .row_highlight_style(Style::new().reversed())
        .block(Block::bordered().title(format!(" models: {} ", models.len()))),
        list,
        &mut state,
    );
    let Some(m) = models.get(app.model_selected) else {
        f.render_widget(
            Paragraph::new(
                "no models found: `scripts/setup.sh` fetches the face models, `facereel train blink` makes a classifier",
            )
            .block(Block::bordered()),
            detail,
        );
        return;
    };
    let runs = app.model_runs();
    let Some(run) = runs.get(app.run_selected.min(runs.len().saturating_sub(1))) else {
        let mut lines = vec![
            Line::raw(format!("path   {}", m.path)),
            Line::raw(format!(
                "sha256 {}",
                m.sha256.as_deref().unwrap_or("(being computed)")
            )),
        ];
        if let Some(e) = &m.error {
            lines.push(Line::styled(
                format!("unusable: {e}"),
                Style::new().fg(Color::Red),
            ));
        }
        lines.extend(m.metadata.iter().map(|l| Line::raw(l.clone())));
        if matches!(m.kind.as_str(), "blink" | "special") {
            lines.push(Line::styled(
                format!("no evaluation yet: facereel eval --model {}", m.path),
                Style::new().fg(Color::DarkGray),
            ));
        }
        f.render_widget(
            Paragraph::new(lines).block(Block::bordered().title(" model ")),
            detail,
        );
        return;
    };
    draw_run(f, run, runs.len(), app.run_selected, detail);
}

/// A JSON array of strings (anything else: none).
fn strings(v: &Value) -> Vec<String> {
    v.as_array()
        .map(|a| {
            a.iter()
                .filter_map(|s| s.as_str().map(String::from))
                .collect()
        })
        .unwrap_or_default()
}

fn num(v: &Value) -> String {
    v.as_f64()
        .map(|x| format!("{x:.3}"))
        .unwrap_or_else(|| "-".into())
}

fn draw_run(f: &mut Frame, run: &EvalRun, n: usize, selected: usize, area: Rect) {
    let title = format!(
        " run {} ({}/{}, h/l) · {} · split {} · {} frames · threshold {} · {} ",
        run.id,
        selected + 1,
        n,
        run.kind,
        run.split,
        run.frames,
        run.threshold,
        run.at
    );
    let block = Block::bordered().title(title);
    let inner = block.inner(area);
    f.render_widget(block, area);
    if run.kind == "l2w" {
        draw_similarity(f, run, inner);
        return;
    }
    let m = &run.metrics;
    let outputs: Vec<&Value> = m["outputs"]
        .as_array()
        .map(|a| a.iter().collect())
        .unwrap_or_default();
    let out_h = outputs.len() as u16 + 1;
    let [top, bottom] =
        Layout::vertical([Constraint::Length(out_h), Constraint::Min(1)]).areas(inner);
    let rows = outputs.iter().map(|o| {
        Row::new(vec![
            Cell::from(o["output"].as_str().unwrap_or("?").to_string()),
            Cell::from(num(&o["mae"])),
            Cell::from(num(&o["accuracy"])),
            Cell::from(num(&o["precision"])),
            Cell::from(num(&o["recall"])),
            Cell::from(num(&o["f1"])),
            Cell::from(num(&o["roc_auc"])),
        ])
    });
    f.render_widget(
        Table::new(rows, [Constraint::Length(12); 7]).header(
            Row::new([
                "output",
                "MAE",
                "accuracy",
                "precision",
                "recall",
                "F1",
                "ROC AUC",
            ])
            .style(Style::new().bold()),
        ),
        top,
    );
    let [conf, actors] =
        Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(bottom);
    // The confusion matrix: clip label (rows) x predicted state (columns).
    let states = strings(&m["confusion"]["states"]);
    let labels = strings(&m["confusion"]["labels"]);
    let mut head = vec![Cell::from("label \\ predicted")];
    head.extend(states.iter().map(|s| Cell::from(s.clone())));
    let rows = labels.iter().enumerate().map(|(i, l)| {
        let mut cells = vec![Cell::from(l.clone())];
        if let Some(row) = m["confusion"]["counts"][i].as_array() {
            cells.extend(row.iter().map(|c| Cell::from(c.to_string())));
        }
        Row::new(cells)
    });
    let mut widths = vec![Constraint::Length(17)];
    widths.extend(states.iter().map(|_| Constraint::Length(10)));
    f.render_widget(
        Table::new(rows, widths)
            .header(Row::new(head).style(Style::new().bold()))
            .block(Block::new().title("confusion")),
        conf,
    );
    // Per actor: frames and each output's accuracy and F1.
    let per: Vec<&Value> = m["per_actor"]
        .as_array()
        .map(|a| a.iter().collect())
        .unwrap_or_default();
    let rows = per.iter().map(|a| {
        let mut cells = vec![
            Cell::from(a["actor"].as_str().unwrap_or("?").to_string()),
            Cell::from(a["frames"].to_string()),
        ];
        for o in a["outputs"].as_array().into_iter().flatten() {
            cells.push(Cell::from(format!(
                "{} {}",
                num(&o["accuracy"]),
                num(&o["f1"])
            )));
        }
        Row::new(cells)
    });
    let mut head = vec![Cell::from("actor"), Cell::from("frames")];
    head.extend(
        outputs
            .iter()
            .map(|o| Cell::from(format!("{} acc F1", o["output"].as_str().unwrap_or("?")))),
    );
    let mut widths = vec![Constraint::Min(8), Constraint::Length(6)];
    widths.extend(outputs.iter().map(|_| Constraint::Length(20)));
    f.render_widget(
        Table::new(rows, widths)
            .header(Row::new(head).style(Style::new().bold()))
            .block(Block::new().title("per actor")),
        actors,
    );
}

/// A landmarks-to-weights run (`facereel eval-retarget`): the landmark
/// similarity over all frames, per clip and per label.
fn draw_similarity(f: &mut Frame, run: &EvalRun, area: Rect) {
    let m = &run.metrics;
    let [head, tables] = Layout::vertical([Constraint::Length(1), Constraint::Min(1)]).areas(area);
    f.render_widget(
        Paragraph::new(format!(
            "landmark similarity {} (template px², lower is better)",
            num(&m["mean"])
        ))
        .bold(),
        head,
    );
    let [clips, labels] =
        Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(tables);
    for (key, title, area) in [("per_clip", "clip", clips), ("per_label", "label", labels)] {
        let rows = m[key].as_array().into_iter().flatten().map(|g| {
            Row::new(vec![
                Cell::from(g["key"].as_str().unwrap_or("?").to_string()),
                Cell::from(g["frames"].to_string()),
                Cell::from(num(&g["mean"])),
                Cell::from(num(&g["median"])),
            ])
        });
        f.render_widget(
            Table::new(
                rows,
                [
                    Constraint::Min(8),
                    Constraint::Length(7),
                    Constraint::Length(8),
                    Constraint::Length(8),
                ],
            )
            .header(Row::new([title, "frames", "mean", "median"]).style(Style::new().bold()))
            .block(Block::new().title(format!("per {title}"))),
            area,
        );
    }
}
