//! The demo page (`web/www/`) in headless Chromium on WebGPU: builds the bindings,
//! assembles the site under `target/wasm/site` (page, bindings, shipped weights, example
//! frames), serves it from this test, loads it with `?autorun` through chromedriver
//! (WebDriver over plain HTTP), waits for the inference, takes a screenshot and checks that
//! it shows what it should: a traversability map with both traversable and blocked cells,
//! and candidate paths drawn over the frame. The screenshot is kept at
//! `target/wasm/demo.png`. Missing tools fail with what to install.
#![cfg(not(target_arch = "wasm32"))]

mod common;

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};

use common::tool;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use base64::Engine as _;
use serde_json::{json, Value};

const CANDIDATE_COLOURS: [[u8; 3]; 4] = [
    [0xe6, 0x19, 0x4b],
    [0x3c, 0xb4, 0x4b],
    [0x43, 0x63, 0xd8],
    [0xf5, 0x82, 0x31],
];

fn run(cmd: &mut Command, what: &str) {
    let out = cmd.output().unwrap_or_else(|e| panic!("{what}: {e}"));
    assert!(
        out.status.success(),
        "{what} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Page, bindings and assets in one folder.
fn build_site(root: &Path, target_dir: &Path) -> PathBuf {
    run(
        Command::new(env!("CARGO"))
            .current_dir(root)
            .args([
                "build",
                "--release",
                "-p",
                "embodied-diffusion-web",
                "--target",
                "wasm32-unknown-unknown",
                "--lib",
            ])
            .env("CARGO_TARGET_DIR", target_dir),
        "building the web bindings for wasm32",
    );
    let site = target_dir.join("site");
    let _ = std::fs::remove_dir_all(&site);
    std::fs::create_dir_all(site.join("assets")).unwrap();
    let wasm_bindgen = tool(
        "wasm-bindgen",
        "ED_WASM_BINDGEN",
        "cargo install wasm-bindgen-cli --version 0.2.130",
    );
    run(
        Command::new(wasm_bindgen)
            .args(["--target", "web", "--out-dir"])
            .arg(site.join("pkg"))
            .arg(target_dir.join("wasm32-unknown-unknown/release/embodied_diffusion_web.wasm")),
        "wasm-bindgen",
    );
    for f in ["index.html", "main.js"] {
        std::fs::copy(root.join("web/www").join(f), site.join(f)).unwrap();
    }
    for f in [
        "weights/default.safetensors",
        "examples/corridor.png",
        "examples/gate_ugv.png",
    ] {
        let p = root.join(f);
        std::fs::copy(&p, site.join("assets").join(p.file_name().unwrap())).unwrap();
    }
    site
}

/// A static file server on a free port, one thread per request.
fn serve(site: PathBuf) -> u16 {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    std::thread::spawn(move || {
        for stream in listener.incoming().flatten() {
            let site = site.clone();
            std::thread::spawn(move || respond(stream, &site));
        }
    });
    port
}

fn respond(mut stream: TcpStream, site: &Path) {
    let mut buf = [0u8; 4096];
    let n = stream.read(&mut buf).unwrap_or(0);
    let request = String::from_utf8_lossy(&buf[..n]);
    let path = request.split_whitespace().nth(1).unwrap_or("/");
    let path = path.split('?').next().unwrap_or("/");
    let rel = if path == "/" {
        "index.html"
    } else {
        path.trim_start_matches('/')
    };
    let file = site.join(rel);
    let (status, body) = match (rel.contains(".."), std::fs::read(&file)) {
        (false, Ok(b)) => ("200 OK", b),
        _ => ("404 Not Found", Vec::new()),
    };
    let kind = match file.extension().and_then(|e| e.to_str()) {
        Some("html") => "text/html",
        Some("js") => "text/javascript",
        Some("wasm") => "application/wasm",
        Some("png") => "image/png",
        _ => "application/octet-stream",
    };
    let head = format!("HTTP/1.0 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n", body.len());
    let _ = stream
        .write_all(head.as_bytes())
        .and_then(|_| stream.write_all(&body));
}

/// One WebDriver command over HTTP/1.1 with `Connection: close` (chromedriver answers with
/// a Content-Length and closes); returns its `value`.
fn webdriver(port: u16, method: &str, path: &str, body: Option<Value>) -> Value {
    let mut stream = TcpStream::connect(("127.0.0.1", port)).expect("connecting to chromedriver");
    let body = body.map(|b| b.to_string()).unwrap_or_default();
    let request = format!(
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    stream.write_all(request.as_bytes()).unwrap();
    // It says `Connection: close` but keeps the socket open: read Content-Length bytes.
    let mut answer = Vec::new();
    let mut chunk = [0u8; 65536];
    let body_start = loop {
        let n = stream
            .read(&mut chunk)
            .expect("reading chromedriver's answer");
        assert!(
            n > 0,
            "chromedriver closed the connection: {}",
            String::from_utf8_lossy(&answer)
        );
        answer.extend_from_slice(&chunk[..n]);
        if let Some(i) = answer.windows(4).position(|w| w == b"\r\n\r\n") {
            break i + 4;
        }
    };
    let head = String::from_utf8_lossy(&answer[..body_start]).to_lowercase();
    let length: usize = head
        .lines()
        .find_map(|l| l.strip_prefix("content-length:"))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("chromedriver's answer has no Content-Length: {head}"));
    while answer.len() < body_start + length {
        let n = stream
            .read(&mut chunk)
            .expect("reading chromedriver's answer");
        assert!(n > 0, "chromedriver's answer ended early");
        answer.extend_from_slice(&chunk[..n]);
    }
    let json = String::from_utf8_lossy(&answer[body_start..body_start + length]);
    let json = json.as_ref();
    let v: Value = serde_json::from_str(json)
        .unwrap_or_else(|e| panic!("chromedriver {method} {path}: {e}: {json}"));
    if v["value"].get("error").is_some() {
        panic!("chromedriver {method} {path}: {}", v["value"]);
    }
    v["value"].clone()
}

struct Driver(Child);

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn demo_page_draws_the_map_and_the_candidates() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let target_dir = root.join("target/wasm");
    let site = build_site(&root, &target_dir);
    let site_port = serve(site);

    let chromedriver = tool(
        "chromedriver",
        "CHROMEDRIVER",
        "apt-get install chromium chromium-driver",
    );
    let driver_port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let _driver = Driver(
        Command::new(chromedriver)
            .arg(format!("--port={driver_port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("starting chromedriver"),
    );
    let started = Instant::now();
    while TcpStream::connect(("127.0.0.1", driver_port)).is_err() {
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "chromedriver did not start"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let flags: Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("web/webdriver.json")).unwrap())
            .unwrap();
    let mut args = flags["goog:chromeOptions"]["args"]
        .as_array()
        .unwrap()
        .clone();
    args.push(json!("--window-size=1280,1000"));
    let session = webdriver(
        driver_port,
        "POST",
        "/session",
        Some(json!({"capabilities": {"alwaysMatch": {"goog:chromeOptions": {"args": args}}}})),
    );
    let id = session["sessionId"].as_str().unwrap().to_string();
    webdriver(
        driver_port,
        "POST",
        &format!("/session/{id}/url"),
        Some(json!({"url": format!("http://127.0.0.1:{site_port}/?autorun&candidates=4&steps=4")})),
    );

    // The page sets body[data-state] to "done" after an inference, "error" on a failure.
    let script = |s: &str| {
        webdriver(
            driver_port,
            "POST",
            &format!("/session/{id}/execute/sync"),
            Some(json!({"script": s, "args": []})),
        )
    };
    let started = Instant::now();
    let status = loop {
        let state = script("return [document.body.dataset.state || '', document.getElementById('status').textContent]");
        let (state, text) = (
            state[0].as_str().unwrap_or("").to_string(),
            state[1].as_str().unwrap_or("").to_string(),
        );
        if state == "done" || state == "error" {
            break text;
        }
        assert!(
            started.elapsed() < Duration::from_secs(600),
            "the page did not finish in 10 minutes: {text}"
        );
        std::thread::sleep(Duration::from_millis(500));
    };
    eprintln!("demo page: {status}");
    assert!(
        status.starts_with("ran on gpu"),
        "the page reports: {status}"
    );

    let rect = |el: &str| {
        let r = script(&format!("const r = document.getElementById('{el}').getBoundingClientRect(); return [r.x, r.y, r.width, r.height, window.devicePixelRatio]"));
        let f = |i: usize| r[i].as_f64().unwrap();
        (f(0) * f(4), f(1) * f(4), f(2) * f(4), f(3) * f(4))
    };
    let (frame_rect, map_rect) = (rect("frame"), rect("map"));
    let png = base64::engine::general_purpose::STANDARD
        .decode(
            webdriver(
                driver_port,
                "GET",
                &format!("/session/{id}/screenshot"),
                None,
            )
            .as_str()
            .unwrap(),
        )
        .unwrap();
    let _ = webdriver(driver_port, "DELETE", &format!("/session/{id}"), None);
    std::fs::write(target_dir.join("demo.png"), &png).unwrap();
    let shot = image::load_from_memory(&png).unwrap().to_rgb8();
    let pixels_in = |(x, y, w, h): (f64, f64, f64, f64)| {
        let (x0, y0) = (x.max(0.0) as u32, y.max(0.0) as u32);
        let (x1, y1) = (
            ((x + w) as u32).min(shot.width()),
            ((y + h) as u32).min(shot.height()),
        );
        (y0..y1)
            .flat_map(move |y| (x0..x1).map(move |x| (x, y)))
            .map(|(x, y)| shot.get_pixel(x, y).0)
            .collect::<Vec<_>>()
    };
    // The map: the page colours T as (255 - 255 T, 255 T, 40): both ends must be there.
    let map = pixels_in(map_rect);
    assert!(!map.is_empty(), "the map canvas is off the screenshot");
    let traversable = map.iter().filter(|p| p[1] > 180 && p[0] < 80).count();
    let blocked = map.iter().filter(|p| p[0] > 180 && p[1] < 80).count();
    eprintln!(
        "map: {traversable} traversable and {blocked} blocked pixels of {}",
        map.len()
    );
    assert!(
        traversable > map.len() / 50 && blocked > map.len() / 50,
        "the map is blank or uniform: {traversable} traversable, {blocked} blocked of {}",
        map.len()
    );
    // The paths: pixels of the candidates' colours over the frame.
    let frame = pixels_in(frame_rect);
    let near = |p: &[u8; 3], c: &[u8; 3]| {
        p.iter()
            .zip(c)
            .all(|(a, b)| (*a as i32 - *b as i32).abs() < 24)
    };
    // The frame itself (the page's default example) may hold such colours: count only the
    // excess over it.
    let source = image::open(root.join("examples/corridor.png"))
        .unwrap()
        .to_rgb8();
    let drawn: Vec<i64> = CANDIDATE_COLOURS
        .iter()
        .map(|c| {
            frame.iter().filter(|p| near(p, c)).count() as i64
                - source.pixels().filter(|p| near(&p.0, c)).count() as i64
        })
        .collect();
    eprintln!("candidate colour pixels over the frame, beyond the image's own: {drawn:?}");
    assert!(
        drawn.iter().any(|&n| n > 20),
        "no candidate path is drawn over the frame: {drawn:?}"
    );
}
