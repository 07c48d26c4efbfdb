//! Line and scatter plots as self-contained SVG (no fonts or scripts to fetch): what the reports
//! draw trajectories, deviations and errors with.

use std::fmt::Write;

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Style {
    Line,
    Dashed,
    /// Small crosses, for landmarks and scored points.
    Marks,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    pub color: &'static str,
    pub style: Style,
    pub points: Vec<(f64, f64)>,
}

impl Series {
    pub fn new(name: impl Into<String>, color: &'static str, style: Style, points: Vec<(f64, f64)>) -> Self {
        Self { name: name.into(), color, style, points }
    }
}

/// A plot: axes, labels, series. With `equal_aspect`, one unit is as long on both axes (maps).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Plot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub equal_aspect: bool,
}

/// Colours that stay distinguishable in print, one per robot.
pub const PALETTE: [&str; 8] =
    ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf"];

/// A "nice" tick step (1, 2 or 5 × 10ⁿ) giving about `target` ticks over `span`.
pub fn tick_step(span: f64, target: usize) -> f64 {
    if !(span > 0.0 && span.is_finite()) {
        return 1.0;
    }
    let raw = span / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let r = raw / mag;
    let nice = if r <= 1.0 {
        1.0
    } else if r <= 2.0 {
        2.0
    } else if r <= 5.0 {
        5.0
    } else {
        10.0
    };
    nice * mag
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

fn fmt_tick(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 { 0 } else { (-step.log10().floor()) as usize };
    // Snapped to the step (accumulated rounding would print 0 as "-0.0"); + 0.0 turns −0 into 0.
    format!("{:.decimals$}", (v / step).round() * step + 0.0)
}

impl Plot {
    pub fn new(title: impl Into<String>, x_label: impl Into<String>, y_label: impl Into<String>) -> Self {
        Self { title: title.into(), x_label: x_label.into(), y_label: y_label.into(), ..Default::default() }
    }

    pub fn with(mut self, s: Series) -> Self {
        self.series.push(s);
        self
    }

    /// The data bounds over every finite point, padded by 3 %.
    fn bounds(&self) -> (f64, f64, f64, f64) {
        let pts =
            self.series.iter().flat_map(|s| s.points.iter()).filter(|(x, y)| x.is_finite() && y.is_finite());
        let (mut x0, mut x1, mut y0, mut y1) =
            (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for &(x, y) in pts {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if !x0.is_finite() {
            return (0.0, 1.0, 0.0, 1.0);
        }
        let (px, py) = (((x1 - x0) * 0.03).max(1e-9), ((y1 - y0) * 0.03).max(1e-9));
        (x0 - px, x1 + px, y0 - py, y1 + py)
    }

    /// The SVG document, `width × height` pixels.
    pub fn to_svg(&self, width: f64, height: f64) -> String {
        let (ml, mr, mt, mb) = (64.0, 16.0, 32.0, 48.0);
        let legend_h = 18.0 * self.series.len().div_ceil(3) as f64;
        let (pw, ph) = (width - ml - mr, height - mt - mb - legend_h);
        let (mut x0, mut x1, mut y0, mut y1) = self.bounds();
        if self.equal_aspect {
            // Widen the tighter axis so that one unit has the same length on both.
            let scale = ((x1 - x0) / pw).max((y1 - y0) / ph);
            let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
            (x0, x1) = (cx - scale * pw / 2.0, cx + scale * pw / 2.0);
            (y0, y1) = (cy - scale * ph / 2.0, cy + scale * ph / 2.0);
        }
        let sx = |x: f64| ml + (x - x0) / (x1 - x0) * pw;
        let sy = |y: f64| mt + ph - (y - y0) / (y1 - y0) * ph;
        let mut svg = String::new();
        let _ = write!(
            svg,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="12">"#
        );
        let _ = write!(svg, r#"<rect width="100%" height="100%" fill="white"/>"#);
        let _ = write!(
            svg,
            r#"<text x="{}" y="20" text-anchor="middle" font-size="14" font-weight="bold">{}</text>"#,
            width / 2.0,
            escape(&self.title)
        );
        // Grid and ticks.
        let (xs, ys) = (tick_step(x1 - x0, 8), tick_step(y1 - y0, 6));
        let mut x = (x0 / xs).ceil() * xs;
        while x <= x1 {
            let px = sx(x);
            let _ = write!(
                svg,
                r##"<line x1="{px:.1}" y1="{mt}" x2="{px:.1}" y2="{:.1}" stroke="#e5e5e5"/><text x="{px:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
                mt + ph,
                mt + ph + 16.0,
                fmt_tick(x, xs)
            );
            x += xs;
        }
        let mut y = (y0 / ys).ceil() * ys;
        while y <= y1 {
            let py = sy(y);
            let _ = write!(
                svg,
                r##"<line x1="{ml}" y1="{py:.1}" x2="{:.1}" y2="{py:.1}" stroke="#e5e5e5"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
                ml + pw,
                ml - 6.0,
                py + 4.0,
                fmt_tick(y, ys)
            );
            y += ys;
        }
        let _ = write!(
            svg,
            r##"<rect x="{ml}" y="{mt}" width="{pw:.1}" height="{ph:.1}" fill="none" stroke="#444"/>"##
        );
        let _ = write!(
            svg,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            ml + pw / 2.0,
            mt + ph + 34.0,
            escape(&self.x_label)
        );
        let _ = write!(
            svg,
            r#"<text transform="translate(14 {:.1}) rotate(-90)" text-anchor="middle">{}</text>"#,
            mt + ph / 2.0,
            escape(&self.y_label)
        );
        let _ = write!(
            svg,
            r#"<defs><clipPath id="area"><rect x="{ml}" y="{mt}" width="{pw:.1}" height="{ph:.1}"/></clipPath></defs><g clip-path="url(#area)">"#
        );
        for s in &self.series {
            match s.style {
                Style::Line | Style::Dashed => {
                    let dash = if s.style == Style::Dashed { r#" stroke-dasharray="5 3""# } else { "" };
                    // A non-finite point breaks the line (gaps in the data are not bridged).
                    for run in s.points.split(|(x, y)| !(x.is_finite() && y.is_finite())) {
                        if run.len() < 2 {
                            continue;
                        }
                        let mut d = String::new();
                        for (k, (x, y)) in run.iter().enumerate() {
                            let _ =
                                write!(d, "{}{:.1} {:.1} ", if k == 0 { "M" } else { "L" }, sx(*x), sy(*y));
                        }
                        let _ = write!(
                            svg,
                            r#"<path d="{}" fill="none" stroke="{}" stroke-width="1.4"{dash}/>"#,
                            d.trim_end(),
                            s.color
                        );
                    }
                }
                Style::Marks => {
                    for (x, y) in s.points.iter().filter(|(x, y)| x.is_finite() && y.is_finite()) {
                        let (px, py) = (sx(*x), sy(*y));
                        let _ = write!(
                            svg,
                            r#"<path d="M{:.1} {:.1}L{:.1} {:.1}M{:.1} {:.1}L{:.1} {:.1}" stroke="{}" stroke-width="1.5"/>"#,
                            px - 4.0,
                            py - 4.0,
                            px + 4.0,
                            py + 4.0,
                            px - 4.0,
                            py + 4.0,
                            px + 4.0,
                            py - 4.0,
                            s.color
                        );
                    }
                }
            }
        }
        svg.push_str("</g>");
        // Legend, three entries a row, under the plot.
        for (k, s) in self.series.iter().enumerate() {
            let (col, row) = (k % 3, k / 3);
            let (lx, ly) = (ml + col as f64 * pw / 3.0, mt + ph + mb + 4.0 + row as f64 * 18.0);
            let dash = if s.style == Style::Dashed { r#" stroke-dasharray="5 3""# } else { "" };
            let _ = write!(
                svg,
                r#"<line x1="{lx:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{}" stroke-width="2"{dash}/><text x="{:.1}" y="{:.1}">{}</text>"#,
                ly - 4.0,
                lx + 22.0,
                ly - 4.0,
                s.color,
                lx + 28.0,
                ly,
                escape(&s.name)
            );
        }
        svg.push_str("</svg>\n");
        svg
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_one_two_or_five_times_a_power_of_ten() {
        // span / target rounded up to 1, 2, 5 or 10 × 10ⁿ
        for (span, target, step) in
            [(10.0, 5, 2.0), (0.9, 8, 0.2), (0.8, 8, 0.1), (600.0, 8, 100.0), (3.0, 6, 0.5)]
        {
            assert!(
                (tick_step(span, target) - step).abs() < 1e-12,
                "{span}/{target}: {}",
                tick_step(span, target)
            );
        }
        assert_eq!(tick_step(f64::NAN, 6), 1.0);
        assert_eq!(fmt_tick(-1e-17, 0.1), "0.0");
    }

    #[test]
    fn an_svg_has_every_series_and_breaks_lines_at_gaps() {
        let plot = Plot::new("t <1>", "x", "y")
            .with(Series::new(
                "a & b",
                PALETTE[0],
                Style::Line,
                vec![(0.0, 0.0), (1.0, 1.0), (f64::NAN, 0.0), (2.0, 0.0), (3.0, 1.0)],
            ))
            .with(Series::new("m", PALETTE[1], Style::Marks, vec![(1.0, 0.5)]));
        let svg = plot.to_svg(640.0, 400.0);
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<path d=\"M").count(), 3, "two line runs and one mark");
        assert!(svg.contains("a &amp; b") && svg.contains("t &lt;1&gt;"));
        assert!(!svg.contains("NaN"));
    }
}
