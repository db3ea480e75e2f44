//! The report in a real browser: headless Chromium (Debian `chromium`,
//! scripts/install-chromium.sh) opens a tiny demo's report from a file:// URL; every image
//! must have loaded (naturalWidth > 0) and the tables must be there; a screenshot is taken
//! (kept in $BEVGRAPH_SCREENSHOT_DIR when set, to be looked at). Skipped, saying so, when
//! Chromium is missing; with `BEVGRAPH_REQUIRE_CHROMIUM=1` (CI) it must run.

use std::path::Path;
use std::process::Command;

use crate::common::tiny_demo;

fn chromium() -> Option<&'static str> {
    ["chromium", "chromium-browser", "google-chrome"]
        .into_iter()
        .find(|b| {
            Command::new(b)
                .arg("--version")
                .output()
                .is_ok_and(|o| o.status.success())
        })
}

fn headless(browser: &str, profile: &Path) -> Command {
    let mut c = Command::new(browser);
    c.args([
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--allow-file-access-from-files",
        "--virtual-time-budget=10000",
    ])
    .arg(format!("--user-data-dir={}", profile.display()));
    c
}

/// The check appended to a copy of the page: after `load`, the title says how many images
/// there are, how many loaded, and which tables exist.
const CHECK: &str = r#"<script>
window.addEventListener('load', () => {
  const imgs = Array.from(document.images);
  const loaded = imgs.filter(i => i.complete && i.naturalWidth > 0).length;
  const tables = Array.from(document.querySelectorAll('table')).map(t => t.id).join(',');
  document.title = 'CHECK images=' + imgs.length + ' loaded=' + loaded + ' tables=' + tables;
});
</script>"#;

#[test]
fn the_report_loads_in_chromium() {
    let Some(browser) = chromium() else {
        testkit::skip(
            "the_report_loads_in_chromium",
            testkit::Tool::Chromium,
            "no chromium (scripts/install-chromium.sh installs it)",
        );
        return;
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("demo");
    tiny_demo(tmp.path(), &out, 4);
    let html = std::fs::read_to_string(out.join("index.html")).expect("index.html");
    let checked = html.replacen("</body>", &format!("{CHECK}</body>"), 1);
    let check_page = out.join("check.html");
    std::fs::write(&check_page, checked).expect("write the check page");

    let profile = tempfile::tempdir().expect("profile");
    let dump = headless(browser, profile.path())
        .arg("--dump-dom")
        .arg(format!("file://{}", check_page.display()))
        .output()
        .expect("run chromium");
    let dom = String::from_utf8_lossy(&dump.stdout);
    let title = dom
        .split("<title>")
        .nth(1)
        .and_then(|t| t.split("</title>").next())
        .unwrap_or_else(|| {
            panic!(
                "no title in the DOM; stderr:\n{}",
                String::from_utf8_lossy(&dump.stderr)
            )
        });
    assert!(
        title.starts_with("CHECK "),
        "the check did not run: {title}"
    );
    let field = |k: &str| -> String {
        title
            .split_whitespace()
            .find_map(|f| f.strip_prefix(&format!("{k}=")))
            .unwrap_or_else(|| panic!("{k} in {title}"))
            .to_string()
    };
    let images: usize = field("images").parse().expect("count");
    let loaded: usize = field("loaded").parse().expect("count");
    // 4 samples drawn, 3 pictures each (camera, GT, prediction).
    assert_eq!(images, 12, "{title}");
    assert_eq!(loaded, images, "not every image loaded: {title}");
    let tables = field("tables");
    for t in [
        "lanes-table",
        "curves-table",
        "connectivity-table",
        "objects-table",
        "instances-table",
        "openlane-table",
        "samples-table",
    ] {
        assert!(tables.split(',').any(|x| x == t), "{t} not in {tables}");
    }

    let shot = tmp.path().join("report.png");
    let run = headless(browser, profile.path())
        .arg("--window-size=1300,3000")
        .arg(format!("--screenshot={}", shot.display()))
        .arg(format!("file://{}", out.join("index.html").display()))
        .output()
        .expect("run chromium");
    assert!(
        shot.is_file(),
        "no screenshot; stderr:\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let img = image::open(&shot).expect("a PNG").to_rgb8();
    assert_eq!(img.dimensions(), (1300, 3000));
    let first = img.get_pixel(0, 0);
    assert!(img.pixels().any(|p| p != first), "a blank screenshot");
    if let Some(dir) = std::env::var_os("BEVGRAPH_SCREENSHOT_DIR") {
        let dir = Path::new(&dir);
        std::fs::create_dir_all(dir).expect("screenshot dir");
        std::fs::copy(&shot, dir.join("report.png")).expect("keep the screenshot");
    }
}
