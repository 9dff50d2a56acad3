//! `trace check --report DIR`: an HTML page with the table and, for each failing tensor,
//! a heat map of `|err| / allowed` over its last two axes (reduced by max over the
//! others) and its per-axis profiles, drawn as SVG files by `plotters` (SVG backend).
//! Only plotters' primitives (rectangles, paths) are drawn, so no font feature is
//! needed; titles, axes and legends are HTML text around the pictures.

use std::fmt::Write as _;
use std::path::Path;

use plotters::prelude::*;

use crate::trace::check::{Status, TensorVerdict, TraceReport};
use crate::verify::{render_error_analysis, Precision};
use crate::{Error, Result};

/// The largest heat map drawn, cells per side (larger maps are max-pooled onto this).
const HEAT_MAX: usize = 160;

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// A file-name-safe form of `node/tensor`.
fn file_stem(node: &str, tensor: &str) -> String {
    format!("{node}__{tensor}")
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// The colour of a ratio: white at 0, blue up to the allowance (1), then yellow to red
/// on a log scale up to 1e4 and beyond.
fn colour(r: f64) -> RGBColor {
    if !r.is_finite() {
        return RGBColor(120, 0, 0);
    }
    if r <= 1.0 {
        let t = r.max(0.0);
        let v = (255.0 * (1.0 - 0.6 * t)) as u8;
        return RGBColor(v, v, 255);
    }
    let t = (r.log10() / 4.0).clamp(0.0, 1.0);
    RGBColor(255, (220.0 * (1.0 - t)) as u8, 0)
}

fn draw_err(e: impl std::fmt::Display, path: &Path) -> Error {
    Error::format(path, format!("drawing the report: {e}"))
}

/// Max-pools `rows x cols` values onto at most [`HEAT_MAX`] per side.
fn pool(rows: usize, cols: usize, v: &[f64]) -> (usize, usize, Vec<f64>) {
    let fr = rows.div_ceil(HEAT_MAX).max(1);
    let fc = cols.div_ceil(HEAT_MAX).max(1);
    let (pr, pc) = (rows.div_ceil(fr), cols.div_ceil(fc));
    let mut out = vec![0.0f64; pr * pc];
    for i in 0..rows {
        for j in 0..cols {
            let slot = &mut out[(i / fr) * pc + j / fc];
            let x = v[i * cols + j];
            if x > *slot || x.is_nan() {
                *slot = if x.is_nan() { f64::INFINITY } else { x };
            }
        }
    }
    (pr, pc, out)
}

fn heat_svg(path: &Path, rows: usize, cols: usize, v: &[f64]) -> Result<(usize, usize)> {
    let (pr, pc, pooled) = pool(rows, cols, v);
    let cell = (480 / pr.max(pc)).clamp(2, 40) as i32;
    let (w, h) = (pc as i32 * cell, pr as i32 * cell);
    let root = SVGBackend::new(path, (w as u32, h as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(e, path))?;
    for i in 0..pr {
        for j in 0..pc {
            let (x, y) = (j as i32 * cell, i as i32 * cell);
            root.draw(&Rectangle::new(
                [(x, y), (x + cell, y + cell)],
                colour(pooled[i * pc + j]).filled(),
            ))
            .map_err(|e| draw_err(e, path))?;
        }
    }
    root.present().map_err(|e| draw_err(e, path))?;
    Ok((pr, pc))
}

/// A profile as a line of `log10(ratio)` (clamped to [-3, 6]) against the index, in a
/// frame with a grey line at every power of ten, the allowance (ratio 1) as a red line,
/// a tick under every index (every tenth past 60 indices), and the points clamped at the
/// top (a ratio above 10⁶, or not finite) marked by dark red squares.
fn profile_svg(path: &Path, p: &[f64]) -> Result<()> {
    let (w, h) = (480i32, 170i32);
    let (left, right, top, bottom) = (8i32, w - 8, 8i32, h - 18);
    let root = SVGBackend::new(path, (w as u32, h as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(e, path))?;
    let (lo, hi) = (-3.0f64, 6.0f64);
    let clamped = |r: f64| !r.is_finite() || (r > 0.0 && r.log10() > hi);
    let y_of_log = |l: f64| bottom - ((l - lo) / (hi - lo) * (bottom - top) as f64) as i32;
    let y_of = |r: f64| {
        let l = if r > 0.0 { r.log10() } else { lo };
        y_of_log(if l.is_finite() { l.clamp(lo, hi) } else { hi })
    };
    let n = p.len().max(1);
    let x_of = |i: usize| left + ((i as f64 + 0.5) / n as f64 * (right - left) as f64) as i32;
    let grey = RGBColor(225, 225, 225);
    for decade in (lo as i32)..=(hi as i32) {
        let y = y_of_log(decade as f64);
        root.draw(&PathElement::new(
            vec![(left, y), (right, y)],
            grey.stroke_width(1),
        ))
        .map_err(|e| draw_err(e, path))?;
    }
    root.draw(&Rectangle::new(
        [(left, top), (right, bottom)],
        BLACK.stroke_width(1),
    ))
    .map_err(|e| draw_err(e, path))?;
    let step = if n <= 60 { 1 } else { 10 };
    for i in (0..n).step_by(step) {
        let long = i % (5 * step) == 0;
        let x = x_of(i);
        root.draw(&PathElement::new(
            vec![(x, bottom), (x, bottom + if long { 8 } else { 4 })],
            BLACK.stroke_width(1),
        ))
        .map_err(|e| draw_err(e, path))?;
    }
    root.draw(&PathElement::new(
        vec![(left, y_of(1.0)), (right, y_of(1.0))],
        RED.stroke_width(1),
    ))
    .map_err(|e| draw_err(e, path))?;
    let points: Vec<(i32, i32)> = p
        .iter()
        .enumerate()
        .map(|(i, &r)| (x_of(i), y_of(r)))
        .collect();
    if points.len() == 1 {
        let (x, y) = points[0];
        root.draw(&Circle::new((x, y), 3, BLUE.filled()))
            .map_err(|e| draw_err(e, path))?;
    } else {
        root.draw(&PathElement::new(points.clone(), BLUE.stroke_width(2)))
            .map_err(|e| draw_err(e, path))?;
    }
    for (i, &r) in p.iter().enumerate() {
        if clamped(r) {
            let (x, y) = points[i];
            root.draw(&Rectangle::new(
                [(x - 3, y - 3), (x + 3, y + 3)],
                RGBColor(120, 0, 0).filled(),
            ))
            .map_err(|e| draw_err(e, path))?;
        }
    }
    root.present().map_err(|e| draw_err(e, path))?;
    Ok(())
}

fn tensor_section(out: &mut String, dir: &Path, node: &str, t: &TensorVerdict) -> Result<()> {
    let stem = file_stem(node, &t.name);
    let _ = writeln!(
        out,
        "<h3 id=\"{stem}\">{} / {}</h3>",
        html_escape(node),
        html_escape(&t.name)
    );
    match &t.analysis {
        Some(a) => {
            let _ = writeln!(
                out,
                "<pre>{}</pre>",
                html_escape(&render_error_analysis(&t.name, a))
            );
            if let Some((rows, cols, heat)) = &t.heat {
                let file = format!("{stem}_heat.svg");
                let (pr, pc) = heat_svg(&dir.join(&file), *rows, *cols, heat)?;
                let _ = writeln!(
                    out,
                    "<p>Heat map of |err| / allowed over the last two axes (rows: axis {}, size {rows}; columns: axis {}, size {cols}), the largest value over the other axes{}. White 0, blue up to the allowance, yellow to red beyond it (log scale to 10<sup>4</sup>).</p><img src=\"{file}\" alt=\"heat map\">",
                    a.shape.len() - 2,
                    a.shape.len() - 1,
                    if (pr, pc) != (*rows, *cols) {
                        format!(", max-pooled to {pr} x {pc} cells")
                    } else {
                        String::new()
                    }
                );
            }
            for (k, p) in a.axis_profiles.iter().enumerate() {
                let file = format!("{stem}_axis{k}.svg");
                profile_svg(&dir.join(&file), p)?;
                let _ = writeln!(
                    out,
                    "<p>Axis {k} (size {}): max |err| / allowed over the other axes against the index 0 to {} (a tick per index{}, a long one every {}); log scale 10<sup>-3</sup> to 10<sup>6</sup> with a grey line per power of ten; the red line is the allowance; dark red squares are values clamped at the top (above 10<sup>6</sup> or not finite: {} of them).</p><img src=\"{file}\" alt=\"axis {k} profile\">",
                    p.len(),
                    p.len().saturating_sub(1),
                    if p.len() <= 60 { "" } else { " tenth" },
                    if p.len() <= 60 { 5 } else { 50 },
                    p.iter().filter(|&&r| !r.is_finite() || (r > 0.0 && r.log10() > 6.0)).count()
                );
            }
        }
        None => {
            let _ = writeln!(out, "<p>{}</p>", html_escape(&t.comparison.describe()));
        }
    }
    Ok(())
}

/// Writes `dir/index.html` (and the SVG files it shows); `dir` is created if absent.
pub fn write_report(dir: &Path, report: &TraceReport) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut out = String::new();
    let precision = match report.precision {
        Precision::F64 => "f64",
        Precision::F32 => "f32",
    };
    let _ = writeln!(
        out,
        "<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>liga-ref trace check: {}</title>\n<style>body{{font-family:sans-serif;margin:2em}} table{{border-collapse:collapse}} td,th{{border:1px solid #ccc;padding:2px 8px;text-align:left}} .fail{{background:#fdd}} .pass{{background:#dfd}} .nc{{background:#eee}} .bad{{background:#fd9}} pre{{background:#f6f6f6;padding:0.5em}}</style></head><body>",
        html_escape(&report.source)
    );
    let _ = writeln!(
        out,
        "<h1>liga-ref trace check</h1><p>Trace <code>{}</code>: {} profile, {} step, precision {precision}{}.</p>",
        html_escape(&report.source),
        html_escape(&report.profile),
        html_escape(&report.step),
        report
            .implementation
            .as_deref()
            .map(|i| format!("; implementation: {}", html_escape(i)))
            .unwrap_or_default()
    );
    let _ = writeln!(
        out,
        "<p><b>First divergent op:</b> {}</p>",
        report
            .first_divergent()
            .map(|n| format!(
                "<a href=\"#node-{0}\">{0}</a> ({1})",
                html_escape(&n.node),
                html_escape(&n.op)
            ))
            .unwrap_or_else(|| "none".into())
    );
    let _ = writeln!(
        out,
        "<table><tr><th>node</th><th>status</th><th>worst |err| / allowed</th><th>worst element</th>{}</tr>",
        if report.chain { "<th>chained drift</th>" } else { "" }
    );
    for n in &report.nodes {
        let class = match n.status {
            Status::Pass => "pass",
            Status::Fail => "fail",
            Status::BadInput(_) => "bad",
            _ => "nc",
        };
        let worst = n.worst();
        let drift = n
            .tensors
            .iter()
            .filter_map(|t| t.drift.as_ref().map(|d| d.worst_ratio))
            .fold(None, |m: Option<f64>, r| Some(m.map_or(r, |m| m.max(r))));
        let _ = writeln!(
            out,
            "<tr class=\"{class}\" id=\"node-{}\"><td>{}</td><td>{}</td><td>{}</td><td>{}</td>{}</tr>",
            html_escape(&n.node),
            html_escape(&n.node),
            html_escape(&n.status.label()),
            worst.map(|t| format!("{:.3e}", t.worst_ratio)).unwrap_or_else(|| "-".into()),
            worst
                .map(|t| html_escape(&format!(
                    "{}{}",
                    t.name,
                    t.comparison.worst.as_ref().map(|w| format!("{:?}", w.index)).unwrap_or_default()
                )))
                .unwrap_or_else(|| "-".into()),
            if report.chain {
                format!(
                    "<td>{}</td>",
                    drift
                        .map(|d| format!("{d:.3e}"))
                        .or_else(|| n.chain_note.clone())
                        .map(|s| html_escape(&s))
                        .unwrap_or_else(|| "-".into())
                )
            } else {
                String::new()
            }
        );
    }
    let _ = writeln!(out, "</table>");
    for n in &report.nodes {
        let failing: Vec<&TensorVerdict> =
            n.tensors.iter().filter(|t| !t.comparison.passed).collect();
        if failing.is_empty() && n.notes.is_empty() {
            continue;
        }
        let _ = writeln!(
            out,
            "<h2>{} ({})</h2>",
            html_escape(&n.node),
            html_escape(&n.op)
        );
        for note in &n.notes {
            let _ = writeln!(out, "<p>Note: {}</p>", html_escape(note));
        }
        for t in failing {
            tensor_section(&mut out, dir, &n.node, t)?;
        }
    }
    let _ = writeln!(out, "</body></html>");
    let path = dir.join("index.html");
    std::fs::write(&path, out).map_err(|e| Error::io(&path, e))
}
