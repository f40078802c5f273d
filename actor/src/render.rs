//! Draws one episode of a task so a person can judge a policy by looking at it: the Reacher
//! from above (arm, target, fingertip trail), the double pendulum from the side (rail, cart,
//! poles, tip trail), with the return in the title. Writes SVG, PNG or an animated GIF, chosen
//! by the output's extension; the bitmaps come from a tiny rasteriser with a built-in 5×7 font
//! (no font files or plotting stack to install).

use std::borrow::Cow;
use std::fmt::Write as _;
use std::path::Path;

use common::config::Resolved;
use common::policy::{FlatPolicy, MAX_ACT};
use common::task::Task;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::env::Env;
use crate::env::double_pendulum::DoublePendulum;
use crate::env::reacher::Reacher;

/// Why an episode could not be rendered.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The task has no simulated environment to draw.
    #[error("task `{0}` cannot be rendered; allowed: reacher, double-pendulum")]
    Unsupported(&'static str),
    /// The output's extension names no known format.
    #[error("cannot tell the format of {0}; allowed extensions: .png, .svg, .gif")]
    Format(String),
    /// Writing the file failed.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The output file.
        path: String,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The PNG encoder failed.
    #[error("PNG encoding failed: {0}")]
    Png(#[from] png::EncodingError),
    /// The GIF encoder failed.
    #[error("GIF encoding failed: {0}")]
    Gif(#[from] gif::EncodingError),
}

/// One recorded agent step: the drawn pose and the trail point.
#[derive(Debug, Clone)]
struct Frame {
    /// The articulated body as a polyline (base → … → tip), m.
    body: Vec<[f32; 2]>,
    /// Point the trail follows (fingertip or pole tip), m.
    tip: [f32; 2],
}

/// A recorded episode.
#[derive(Debug, Clone)]
pub struct Episode {
    task: Task,
    frames: Vec<Frame>,
    /// The Reacher's target, m.
    target: Option<[f32; 2]>,
    /// Undiscounted return of the episode.
    pub episode_return: f64,
    /// Physics steps taken.
    pub physics_steps: usize,
    /// Whether the episode ended in a terminal state (else by its time limit).
    pub terminated: bool,
    title: String,
}

/// Plays one episode of `r`'s task with seed `seed`: the policy's mean action, or uniform
/// random actions in [-1, 1] without a policy. Seeds and action draws match `actor eval`, so
/// the return equals that of eval's first episode with the same seed.
pub fn record(r: &Resolved, policy: Option<&FlatPolicy>, seed: u64) -> Result<Episode, RenderError> {
    let dt = r.config.physics_dt_ms as f32 / 1000.0;
    match r.config.task {
        Task::Reacher => {
            let mut env = Reacher::with_dynamics(dt, r.config.dynamics);
            Ok(play(
                r,
                &mut env,
                policy,
                seed,
                |e| (vec![[0.0, 0.0], e.elbow(), e.fingertip()], e.fingertip()),
                |e| Some(e.target()),
            ))
        }
        Task::DoublePendulum => {
            let mut env = DoublePendulum::with_dynamics(dt, r.config.dynamics);
            Ok(play(
                r,
                &mut env,
                policy,
                seed,
                |e| {
                    let p = e.joint_points();
                    (p.to_vec(), p[2])
                },
                |_| None,
            ))
        }
        t @ (Task::UrReacher2 | Task::Gymnasium) => Err(RenderError::Unsupported(t.name())),
    }
}

fn play<E: Env>(
    r: &Resolved,
    env: &mut E,
    policy: Option<&FlatPolicy>,
    seed: u64,
    pose: impl Fn(&E) -> (Vec<[f32; 2]>, [f32; 2]),
    target: impl Fn(&E) -> Option<[f32; 2]>,
) -> Episode {
    // The same streams as `run::evaluate`: the env draws from `seed`, actions from stream 7.
    let mut env_rng = ChaCha8Rng::seed_from_u64(seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(7);
    env.reset(&mut env_rng);
    let n = env.act_dim();
    let mut obs = vec![0.0; env.obs_dim()];
    let mut action = [0f32; MAX_ACT];
    let mut frames = Vec::new();
    let (body, tip) = pose(env);
    frames.push(Frame { body, tip });
    let (mut ret, mut steps, mut terminated) = (0f64, 0usize, false);
    while steps < r.episode_physics_steps && !terminated {
        env.observe(&mut obs);
        match policy {
            Some(p) => p.mean(&obs, &mut action),
            None => action[..n].iter_mut().for_each(|a| *a = rng.random_range(-1.0f32..=1.0)),
        }
        env.set_action(&action[..n]);
        let mut reward = 0f32;
        for _ in 0..r.action_repeat {
            let s = env.step();
            reward += s.reward;
            steps += 1;
            if s.terminated {
                terminated = true;
                break;
            }
            if steps >= r.episode_physics_steps {
                break;
            }
        }
        ret += f64::from(reward);
        let (body, tip) = pose(env);
        frames.push(Frame { body, tip });
    }
    let who = if policy.is_some() { "policy mean" } else { "random policy" };
    let end = if terminated { "fell" } else { "time limit" };
    let title = format!(
        "{}  return {ret:.2}  ({who}, seed {seed}, {:.2} s, {end})",
        r.config.task.name(),
        steps as f64 * r.config.physics_dt_ms / 1000.0
    );
    Episode {
        task: r.config.task,
        frames,
        target: target(env),
        episode_return: ret,
        physics_steps: steps,
        terminated,
        title,
    }
}

/// Canvas size, px.
const W: usize = 560;
/// Canvas height, px (the top `TITLE_H` rows hold the title).
const H: usize = 600;
/// Height of the title band, px.
const TITLE_H: usize = 40;

/// Palette (RGB): background, grid, text, body, faint body, target, trail shades (old → new),
/// joints.
const PALETTE: [[u8; 3]; 10] = [
    [255, 255, 255],
    [225, 225, 225],
    [20, 20, 20],
    [40, 40, 60],
    [190, 190, 200],
    [220, 40, 40],
    [170, 200, 240],
    [100, 150, 225],
    [30, 90, 200],
    [240, 160, 20],
];
const BG: u8 = 0;
const GRID: u8 = 1;
const TEXT: u8 = 2;
const BODY: u8 = 3;
const FAINT: u8 = 4;
const TARGET: u8 = 5;
const TRAIL: [u8; 3] = [6, 7, 8];
const JOINT: u8 = 9;

impl Episode {
    /// The title drawn above the picture.
    pub fn title(&self) -> &str {
        &self.title
    }

    /// World window (x0, y0, x1, y1), m, and the drawing's scale, px/m.
    fn view(&self) -> ([f32; 4], f32) {
        let window = match self.task {
            Task::DoublePendulum => [-1.5, -0.6, 1.5, 1.7],
            _ => [-0.3, -0.3, 0.3, 0.3],
        };
        let scale =
            ((W - 20) as f32 / (window[2] - window[0])).min((H - TITLE_H - 20) as f32 / (window[3] - window[1]));
        (window, scale)
    }

    /// World point to pixel (x right, y down).
    fn px(&self, p: [f32; 2]) -> [f32; 2] {
        let (w, s) = self.view();
        let cx = W as f32 / 2.0 - s * (w[0] + w[2]) / 2.0;
        let cy = (TITLE_H + (H - TITLE_H) / 2) as f32 + s * (w[1] + w[3]) / 2.0;
        [cx + s * p[0], cy - s * p[1]]
    }

    /// Writes the picture to `out`: `.svg`, `.png` (the whole episode in one picture) or `.gif`
    /// (one animation frame per agent step).
    pub fn write(&self, out: &Path) -> Result<(), RenderError> {
        let ext = out.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
        let io = |source| RenderError::Io { path: out.display().to_string(), source };
        // Encoded in memory, then written whole (`common::atomic`): a killed render never
        // leaves half a picture under the name.
        let mut bytes = Vec::new();
        match ext.as_deref() {
            Some("svg") => bytes = self.svg().into_bytes(),
            Some("png") => {
                let canvas = self.raster(self.frames.len() - 1, true);
                let mut enc = png::Encoder::new(&mut bytes, W as u32, H as u32);
                enc.set_color(png::ColorType::Indexed);
                enc.set_depth(png::BitDepth::Eight);
                enc.set_palette(PALETTE.concat());
                enc.write_header()?.write_image_data(&canvas.px)?;
            }
            Some("gif") => {
                let mut enc = gif::Encoder::new(&mut bytes, W as u16, H as u16, &PALETTE.concat())?;
                enc.set_repeat(gif::Repeat::Infinite)?;
                // At most ~250 frames: long pendulum episodes skip agent steps.
                let every = self.frames.len().div_ceil(250).max(1);
                for i in (0..self.frames.len()).step_by(every) {
                    let canvas = self.raster(i, false);
                    let frame = gif::Frame {
                        width: W as u16,
                        height: H as u16,
                        buffer: Cow::Borrowed(&canvas.px),
                        // Centiseconds: 16 ms agent steps play at about 2.5× slow motion (GIF
                        // players clamp shorter delays).
                        delay: 4,
                        ..gif::Frame::default()
                    };
                    enc.write_frame(&frame)?;
                }
            }
            _ => return Err(RenderError::Format(out.display().to_string())),
        }
        common::atomic::write_bytes_atomic(out, &bytes).map_err(io)
    }

    /// The picture up to frame `upto`; `ghosts` also draws earlier poses faintly.
    fn raster(&self, upto: usize, ghosts: bool) -> Canvas {
        let mut c = Canvas { px: vec![BG; W * H] };
        self.backdrop(&mut c);
        if ghosts {
            let every = (self.frames.len() / 8).max(1);
            for f in self.frames[..upto].iter().step_by(every) {
                self.draw_body(&mut c, f, FAINT, 2.0);
            }
        }
        let trail: Vec<[f32; 2]> = self.frames[..=upto].iter().map(|f| self.px(f.tip)).collect();
        for (i, w) in trail.windows(2).enumerate() {
            let shade = TRAIL[(3 * i / trail.len().max(1)).min(2)];
            c.line(w[0], w[1], 1.5, shade);
        }
        if let Some(t) = self.target {
            c.disc(self.px(t), 7.0, TARGET);
        }
        self.draw_body(&mut c, &self.frames[upto], BODY, 4.0);
        // Task and return large, the details (policy, seed, length) small underneath.
        let title = self.title.to_ascii_uppercase();
        let (head, details) = title.split_once("  (").unwrap_or((&title, ""));
        c.text(head, 10, 6, 2, TEXT);
        c.text(&format!("({details}"), 10, 26, 1, TEXT);
        c
    }

    fn backdrop(&self, c: &mut Canvas) {
        match self.task {
            Task::DoublePendulum => {
                c.line(self.px([-1.0, 0.0]), self.px([1.0, 0.0]), 2.0, GRID);
                for x in [-1.0, 1.0] {
                    c.line(self.px([x, -0.1]), self.px([x, 0.1]), 2.0, GRID);
                }
                // Below this line for pole 2's centre of mass the episode ends (y + 0.3 = 1).
                c.line(self.px([-1.5, 0.7]), self.px([1.5, 0.7]), 1.0, GRID);
            }
            _ => {
                for i in -3..=3 {
                    let v = i as f32 * 0.1;
                    c.line(self.px([v, -0.3]), self.px([v, 0.3]), 1.0, GRID);
                    c.line(self.px([-0.3, v]), self.px([0.3, v]), 1.0, GRID);
                }
            }
        }
    }

    fn draw_body(&self, c: &mut Canvas, f: &Frame, colour: u8, width: f32) {
        let pts: Vec<[f32; 2]> = f.body.iter().map(|&p| self.px(p)).collect();
        if self.task == Task::DoublePendulum {
            let (_, s) = self.view();
            c.line([pts[0][0] - 0.2 * s, pts[0][1]], [pts[0][0] + 0.2 * s, pts[0][1]], 0.2 * s, colour);
            let mut chain = vec![pts[0]];
            chain.extend(&pts[1..]);
            for w in chain.windows(2) {
                c.line(w[0], w[1], 0.09 * s, colour);
            }
        } else {
            for w in pts.windows(2) {
                c.line(w[0], w[1], width, colour);
            }
        }
        if colour == BODY {
            for p in &pts {
                c.disc(*p, width, JOINT);
            }
        }
    }

    /// The picture as SVG text (the whole episode, like the PNG).
    pub fn svg(&self) -> String {
        let mut s = format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{H}\" viewBox=\"0 0 {W} {H}\">\n\
             <rect width=\"{W}\" height=\"{H}\" fill=\"white\"/>\n\
             <text x=\"10\" y=\"26\" font-family=\"sans-serif\" font-size=\"15\">{}</text>\n",
            self.title
        );
        let hex = |i: u8| {
            let [r, g, b] = PALETTE[i as usize];
            format!("#{r:02x}{g:02x}{b:02x}")
        };
        let poly =
            |pts: &[[f32; 2]]| pts.iter().map(|p| format!("{:.1},{:.1}", p[0], p[1])).collect::<Vec<_>>().join(" ");
        let trail: Vec<[f32; 2]> = self.frames.iter().map(|f| self.px(f.tip)).collect();
        let _ = writeln!(
            s,
            "<polyline points=\"{}\" fill=\"none\" stroke=\"{}\" stroke-width=\"1.5\"/>",
            poly(&trail),
            hex(TRAIL[1])
        );
        let (_, scale) = self.view();
        let width = if self.task == Task::DoublePendulum { 0.09 * scale } else { 4.0 };
        let every = (self.frames.len() / 8).max(1);
        let last = self.frames.len() - 1;
        for (i, f) in self.frames.iter().enumerate() {
            if i != last && i % every != 0 {
                continue;
            }
            let colour = if i == last { BODY } else { FAINT };
            let pts: Vec<[f32; 2]> = f.body.iter().map(|&p| self.px(p)).collect();
            let _ = writeln!(
                s,
                "<polyline points=\"{}\" fill=\"none\" stroke=\"{}\" stroke-width=\"{width:.1}\" stroke-linecap=\"round\"/>",
                poly(&pts),
                hex(colour)
            );
        }
        if let Some(t) = self.target {
            let p = self.px(t);
            let _ = writeln!(s, "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"7\" fill=\"{}\"/>", p[0], p[1], hex(TARGET));
        }
        s.push_str("</svg>\n");
        s
    }
}

/// An indexed-colour bitmap, W × H.
struct Canvas {
    px: Vec<u8>,
}

impl Canvas {
    fn put(&mut self, x: i64, y: i64, colour: u8) {
        if (0..W as i64).contains(&x) && (0..H as i64).contains(&y) {
            self.px[y as usize * W + x as usize] = colour;
        }
    }

    /// A segment of the given width (px), round-capped.
    fn line(&mut self, a: [f32; 2], b: [f32; 2], width: f32, colour: u8) {
        let r = (width / 2.0).max(0.5);
        let (x0, x1) = ((a[0].min(b[0]) - r).floor() as i64, (a[0].max(b[0]) + r).ceil() as i64);
        let (y0, y1) = ((a[1].min(b[1]) - r).floor() as i64, (a[1].max(b[1]) + r).ceil() as i64);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len2 = (dx * dx + dy * dy).max(1e-9);
        for y in y0.max(0)..=y1.min(H as i64 - 1) {
            for x in x0.max(0)..=x1.min(W as i64 - 1) {
                let (px, py) = (x as f32 + 0.5 - a[0], y as f32 + 0.5 - a[1]);
                let t = ((px * dx + py * dy) / len2).clamp(0.0, 1.0);
                let (ex, ey) = (px - t * dx, py - t * dy);
                if ex * ex + ey * ey <= r * r {
                    self.put(x, y, colour);
                }
            }
        }
    }

    fn disc(&mut self, c: [f32; 2], r: f32, colour: u8) {
        self.line(c, c, 2.0 * r, colour);
    }

    /// Upper-case text in the built-in 5×7 font, `scale` px per font pixel.
    fn text(&mut self, s: &str, x: usize, y: usize, scale: usize, colour: u8) {
        for (i, ch) in s.chars().enumerate() {
            let rows = glyph(ch);
            let ox = x + i * 6 * scale;
            if ox + 5 * scale >= W {
                break;
            }
            for (ry, row) in rows.iter().enumerate() {
                for rx in 0..5 {
                    if row >> (4 - rx) & 1 == 1 {
                        for sy in 0..scale {
                            for sx in 0..scale {
                                self.put((ox + rx * scale + sx) as i64, (y + ry * scale + sy) as i64, colour);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Rows (5 bits, most significant on the left) of a 5×7 glyph; unknown characters are blank.
fn glyph(c: char) -> [u8; 7] {
    match c {
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'B' => [30, 17, 17, 30, 17, 17, 30],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'D' => [30, 17, 17, 17, 17, 17, 30],
        'E' => [31, 16, 16, 30, 16, 16, 31],
        'F' => [31, 16, 16, 30, 16, 16, 16],
        'G' => [14, 17, 16, 23, 17, 17, 15],
        'H' => [17, 17, 17, 31, 17, 17, 17],
        'I' => [14, 4, 4, 4, 4, 4, 14],
        'J' => [7, 2, 2, 2, 2, 18, 12],
        'K' => [17, 18, 20, 24, 20, 18, 17],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'M' => [17, 27, 21, 21, 17, 17, 17],
        'N' => [17, 17, 25, 21, 19, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'P' => [30, 17, 17, 30, 16, 16, 16],
        'Q' => [14, 17, 17, 17, 21, 18, 13],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        'U' => [17, 17, 17, 17, 17, 17, 14],
        'V' => [17, 17, 17, 17, 17, 10, 4],
        'W' => [17, 17, 17, 21, 21, 21, 10],
        'X' => [17, 17, 10, 4, 10, 17, 17],
        'Y' => [17, 17, 17, 10, 4, 4, 4],
        'Z' => [31, 1, 2, 4, 8, 16, 31],
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        ',' => [0, 0, 0, 0, 12, 4, 8],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        '/' => [0, 1, 2, 4, 8, 16, 0],
        '+' => [0, 4, 4, 31, 4, 4, 0],
        _ => [0; 7],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::{Overrides, RunConfig};

    fn resolved(file: &str) -> Resolved {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("configs").join(file);
        RunConfig::load(&path, &Overrides::default())
            .expect("config should load")
            .resolve()
            .expect("config should resolve")
    }

    #[test]
    fn a_random_reacher_episode_runs_to_its_time_limit_and_draws_every_format() {
        let r = resolved("reacher.toml");
        let ep = record(&r, None, 3).expect("reacher renders");
        assert_eq!(ep.physics_steps, 1200);
        assert!(!ep.terminated);
        assert_eq!(ep.frames.len(), 1 + 1200 / 8);
        assert!(ep.title().contains(&format!("{:.2}", ep.episode_return)));
        let dir = std::env::temp_dir().join(format!("dtppo-render-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        for ext in ["png", "svg", "gif"] {
            let out = dir.join(format!("episode.{ext}"));
            ep.write(&out).expect("writes");
            let bytes = std::fs::read(&out).expect("reads back");
            let magic: &[u8] = match ext {
                "png" => b"\x89PNG",
                "gif" => b"GIF8",
                _ => b"<svg",
            };
            assert!(bytes.starts_with(magic), "{ext} starts with its magic bytes");
        }
        // The bitmap actually shows something: target red and the arm's colour are present.
        let canvas = ep.raster(ep.frames.len() - 1, true);
        assert!(canvas.px.contains(&TARGET) && canvas.px.contains(&BODY) && canvas.px.contains(&TRAIL[2]));
        assert!(matches!(ep.write(&dir.join("episode.bmp")), Err(RenderError::Format(_))));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_random_double_pendulum_episode_falls() {
        let r = resolved("double_pendulum.toml");
        let ep = record(&r, None, 1).expect("double pendulum renders");
        assert!(ep.terminated, "random forces should topple the poles");
        assert!(ep.physics_steps < r.episode_physics_steps);
        assert!(ep.title().contains("fell"));
    }
}
