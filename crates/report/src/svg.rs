//! Line charts as inline SVG: values in [0, 1] (shown in %) against thresholds.

use std::fmt::Write as _;

use super::html::escape;

/// One curve of a chart.
pub struct Series<'a> {
    /// Legend text.
    pub name: &'a str,
    /// CSS colour.
    pub colour: &'a str,
    /// Values in [0, 1], one per x.
    pub values: &'a [f64],
    /// Dashed line.
    pub dashed: bool,
}

/// A chart of `series` over `xs`, y from 0 to 100 %, x ticks labelled with `x_label(x)`.
pub struct Chart<'a> {
    /// Title above the plot.
    pub title: &'a str,
    /// The x axis caption.
    pub x_caption: &'a str,
    /// The x values (increasing).
    pub xs: &'a [f64],
    /// The curves.
    pub series: Vec<Series<'a>>,
}

const W: f64 = 440.0;
const H: f64 = 280.0;
const LEFT: f64 = 48.0;
const RIGHT: f64 = 16.0;
const TOP: f64 = 30.0;
const BOTTOM: f64 = 46.0;

impl Chart<'_> {
    /// The chart as an `<svg>` element.
    pub fn to_svg(&self) -> String {
        let mut s = String::new();
        let _ = write!(
            s,
            r#"<svg class="chart" xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" role="img" aria-label="{}">"#,
            escape(self.title)
        );
        let _ = write!(
            s,
            r#"<text x="{}" y="18" class="chart-title" text-anchor="middle">{}</text>"#,
            W / 2.0,
            escape(self.title)
        );
        let (x0, x1) = (LEFT, W - RIGHT);
        let (y0, y1) = (H - BOTTOM, TOP);
        let (lo, hi) = match (self.xs.first(), self.xs.last()) {
            (Some(&a), Some(&b)) if b > a => (a, b),
            (Some(&a), _) => (a - 1.0, a + 1.0),
            _ => (0.0, 1.0),
        };
        let px = |x: f64| x0 + (x - lo) / (hi - lo) * (x1 - x0);
        let py = |v: f64| y0 + v.clamp(0.0, 1.0) * (y1 - y0);
        // Horizontal grid and the y labels (%).
        for k in 0..=5 {
            let v = f64::from(k) / 5.0;
            let y = py(v);
            let _ = write!(
                s,
                r##"<line x1="{x0}" y1="{y:.1}" x2="{x1}" y2="{y:.1}" stroke="#ddd"/><text x="{:.1}" y="{:.1}" class="tick" text-anchor="end">{}</text>"##,
                x0 - 6.0,
                y + 4.0,
                k * 20
            );
        }
        for &x in self.xs {
            let xp = px(x);
            let _ = write!(
                s,
                r##"<line x1="{xp:.1}" y1="{y0}" x2="{xp:.1}" y2="{:.1}" stroke="#999"/><text x="{xp:.1}" y="{:.1}" class="tick" text-anchor="middle">{}</text>"##,
                y0 + 4.0,
                y0 + 16.0,
                trim(x)
            );
        }
        let _ = write!(
            s,
            r##"<line x1="{x0}" y1="{y0}" x2="{x1}" y2="{y0}" stroke="#444"/><line x1="{x0}" y1="{y0}" x2="{x0}" y2="{y1}" stroke="#444"/>"##
        );
        let _ = write!(
            s,
            r#"<text x="{:.1}" y="{:.1}" class="axis" text-anchor="middle">{}</text>"#,
            (x0 + x1) / 2.0,
            H - 8.0,
            escape(self.x_caption)
        );
        let _ = write!(
            s,
            r#"<text x="14" y="{:.1}" class="axis" text-anchor="middle" transform="rotate(-90 14 {:.1})">%</text>"#,
            (y0 + y1) / 2.0,
            (y0 + y1) / 2.0
        );
        for (k, series) in self.series.iter().enumerate() {
            let points: Vec<String> = self
                .xs
                .iter()
                .zip(series.values)
                .map(|(&x, &v)| format!("{:.1},{:.1}", px(x), py(v)))
                .collect();
            let dash = if series.dashed {
                r#" stroke-dasharray="6 4""#
            } else {
                ""
            };
            let _ = write!(
                s,
                r#"<polyline fill="none" stroke="{c}" stroke-width="2"{dash} points="{}"/>"#,
                points.join(" "),
                c = escape(series.colour)
            );
            for (&x, &v) in self.xs.iter().zip(series.values) {
                let _ = write!(
                    s,
                    r#"<circle cx="{:.1}" cy="{:.1}" r="3" fill="{c}"><title>{}: {} at {}</title></circle>"#,
                    px(x),
                    py(v),
                    escape(series.name),
                    super::pct(v),
                    trim(x),
                    c = escape(series.colour)
                );
            }
            // Legend, top right inside the plot.
            let ly = y1 + 12.0 + 16.0 * k as f64;
            let _ = write!(
                s,
                r#"<line x1="{:.1}" y1="{ly:.1}" x2="{:.1}" y2="{ly:.1}" stroke="{c}" stroke-width="2"{dash}/><text x="{:.1}" y="{:.1}" class="legend">{}</text>"#,
                x1 - 120.0,
                x1 - 100.0,
                x1 - 94.0,
                ly + 4.0,
                escape(series.name),
                c = escape(series.colour)
            );
        }
        s.push_str("</svg>");
        s
    }
}

/// `0.1` not `0.1000000001`; at most 4 decimals.
fn trim(x: f64) -> String {
    let s = format!("{x:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chart_has_one_polyline_and_a_marker_per_point() {
        let xs = [0.01, 0.02, 0.03];
        let chart = Chart {
            title: "P & R",
            x_caption: "threshold",
            xs: &xs,
            series: vec![
                Series {
                    name: "precision",
                    colour: "#1f77b4",
                    values: &[0.2, 0.5, 0.9],
                    dashed: false,
                },
                Series {
                    name: "recall",
                    colour: "#ff7f0e",
                    values: &[0.1, 0.3, 1.2],
                    dashed: true,
                },
            ],
        };
        let svg = chart.to_svg();
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>"));
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert_eq!(svg.matches("<circle").count(), 6);
        assert!(svg.contains("P &amp; R"));
        // Values are clamped into the plot: 1.2 is drawn at 100 %.
        assert!(svg.contains(&format!("cy=\"{TOP:.1}\"")));
        assert_eq!(trim(0.1), "0.1");
        assert_eq!(trim(0.25), "0.25");
    }
}
