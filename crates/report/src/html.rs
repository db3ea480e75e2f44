//! HTML text: escaping and tables.

use std::fmt::Write as _;

/// `text` with `& < > " '` escaped, safe inside elements and quoted attributes.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// A table cell: text, and whether it is ours (highlighted).
pub struct Row {
    /// The first column (a label).
    pub label: String,
    /// The other cells, plain text (escaped when written).
    pub cells: Vec<String>,
    /// CSS class of the row.
    pub class: &'static str,
}

/// A `<table>` with a header row and `rows`; `id` names it for tests and links.
pub fn table(id: &str, caption: &str, header: &[&str], rows: &[Row]) -> String {
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<table id="{}"><caption>{}</caption><thead><tr>"#,
        escape(id),
        escape(caption)
    );
    for h in header {
        let _ = write!(s, "<th>{}</th>", escape(h));
    }
    s.push_str("</tr></thead><tbody>");
    for r in rows {
        if r.class.is_empty() {
            s.push_str("<tr>");
        } else {
            let _ = write!(s, r#"<tr class="{}">"#, r.class);
        }
        let _ = write!(s, "<th scope=\"row\">{}</th>", escape(&r.label));
        for c in &r.cells {
            let _ = write!(s, "<td>{}</td>", escape(c));
        }
        s.push_str("</tr>");
    }
    s.push_str("</tbody></table>");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escaping_and_tables() {
        assert_eq!(
            escape(r#"<a href="x">'&'</a>"#),
            "&lt;a href=&quot;x&quot;&gt;&#39;&amp;&#39;&lt;/a&gt;"
        );
        let t = table(
            "t",
            "cap <1>",
            &["", "a"],
            &[Row {
                label: "ours".into(),
                cells: vec!["1 < 2".into()],
                class: "ours",
            }],
        );
        assert!(t.contains("<caption>cap &lt;1&gt;</caption>"));
        assert!(t.contains(r#"<tr class="ours"><th scope="row">ours</th><td>1 &lt; 2</td></tr>"#));
    }
}
