//! [`PixelDetector`] and [`TrackingDetector`]: object boxes from flat-colour frames, for videos
//! without annotations (appendix A.7 of the paper uses YOLO-v8 on X-MAGICAL; frames drawn in
//! flat colours without anti-aliasing can be segmented exactly by colour instead).

use serde::{Deserialize, Serialize};

use crate::data::{ObjectBox, ObjectClass};
use crate::error::{Result, VirlError};

/// An 8-bit sRGB colour.
pub type Rgb = [u8; 3];

/// A shape's fill colour and the colour of its outline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ColourPair {
    /// Inside colour.
    pub fill: Rgb,
    /// Outline colour.
    pub outline: Rgb,
}

/// Which neighbours join pixels into one component.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Connectivity {
    /// Left, right, up, down.
    Four,
    /// The four above and the diagonals.
    Eight,
}

/// What [`PixelDetector`] looks for. [`Default`] is the palette of X-MAGICAL and of `virl-envs`'
/// renderer (the colours are copied here: the detector does not need the simulator).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PixelDetectorConfig {
    /// Colours that are never an object (outside the arena, floor, arena outline).
    pub background: Vec<Rgb>,
    /// Colours of the agent (body fill, body outline, pupils; eye whites are the floor's colour).
    pub agent: Vec<Rgb>,
    /// One pair per debris colour; pieces of different pairs are never joined.
    pub debris: Vec<ColourPair>,
    /// One pair per goal colour; the outline may equal a debris fill.
    pub goal: Vec<ColourPair>,
    /// Largest per-channel difference for a pixel to match a colour.
    pub tolerance: u8,
    /// Smallest agent body, debris or goal in pixels (smaller pieces are ignored).
    pub min_area_px: usize,
    /// Which neighbours are connected.
    pub connectivity: Connectivity,
    /// Largest gap between agent pieces that still belong to one agent, as a fraction of the
    /// frame's larger side.
    pub agent_merge_gap: f32,
    /// Largest side of one debris, as a fraction of the frame's larger side: two pieces of one
    /// colour that both touch the agent are joined when their union fits.
    pub debris_max_extent: f32,
}

/// Outside the arena (`virl_envs::colour::BACKGROUND`).
const BACKGROUND: Rgb = [231, 231, 234];
/// Arena floor and eye whites.
const FLOOR: Rgb = [255, 255, 255];
/// Arena outline.
const FLOOR_OUTLINE: Rgb = [200, 200, 204];
/// Robot body fill.
const ROBOT: Rgb = [162, 163, 175];
/// Robot body outline.
const ROBOT_OUTLINE: Rgb = [144, 145, 159];
/// Pupils.
const PUPIL: Rgb = [26, 26, 26];
/// Debris (fill, outline): red, green, blue, yellow.
const DEBRIS: [(Rgb, Rgb); 4] = [
    ([245, 129, 165], [243, 94, 141]),
    ([195, 208, 130], [183, 198, 105]),
    ([135, 185, 211], [110, 170, 202]),
    ([254, 213, 123], [254, 201, 86]),
];
/// Goal fills (the debris fill lightened towards white by 0.485), same order; the outline is
/// the debris fill.
const GOAL_FILL: [Rgb; 4] = [[250, 190, 209], [224, 231, 191], [193, 219, 232], [254, 233, 187]];

impl Default for PixelDetectorConfig {
    fn default() -> Self {
        Self {
            background: vec![BACKGROUND, FLOOR, FLOOR_OUTLINE],
            agent: vec![ROBOT, ROBOT_OUTLINE, PUPIL],
            debris: DEBRIS.iter().map(|&(fill, outline)| ColourPair { fill, outline }).collect(),
            goal: GOAL_FILL.iter().zip(DEBRIS).map(|(&fill, (outline, _))| ColourPair { fill, outline }).collect(),
            tolerance: 8,
            min_area_px: 4,
            connectivity: Connectivity::Eight,
            agent_merge_gap: 0.06,
            debris_max_extent: 0.17,
        }
    }
}

// Pixel labels. Goal colour `i` is `GOAL0 + i`; debris colour `g` is `GOAL0 + goals + 2 g` (fill) and
// one more (outline).
const UNKNOWN: u8 = 0;
const BG: u8 = 1;
const AGENT: u8 = 2;
/// A goal-outline pixel that has a debris colour (taken out of the debris masks).
const RING: u8 = 3;
const GOAL0: u8 = 4;
const NONE: u32 = u32::MAX;
/// Neighbour offsets: the four diagonals, then the four sides (`EIGHT[4..]` is 4-connectivity).
const EIGHT: [(isize, isize); 8] = [(-1, -1), (1, -1), (-1, 1), (1, 1), (0, -1), (-1, 0), (1, 0), (0, 1)];

/// Most colour entries a palette may have (pixel labels are one byte).
const MAX_ENTRIES: usize = 200;

fn chebyshev(a: Rgb, b: Rgb) -> u8 {
    (0..3).map(|i| a[i].abs_diff(b[i])).max().unwrap_or(0)
}

/// A component while it is being built: area, `[x0, y0, x1, y1)` and whether it touches the agent.
#[derive(Debug, Clone, Copy)]
struct Blob {
    label: u8,
    area: usize,
    bbox: [usize; 4],
    touches_agent: bool,
}

impl Blob {
    fn join(&mut self, o: &Blob) {
        self.area += o.area;
        self.bbox = union(self.bbox, o.bbox);
        self.touches_agent |= o.touches_agent;
    }
}

fn union(a: [usize; 4], b: [usize; 4]) -> [usize; 4] {
    [a[0].min(b[0]), a[1].min(b[1]), a[2].max(b[2]), a[3].max(b[3])]
}

/// Gap in pixels between two half-open boxes (0 when they touch or overlap), the larger axis.
fn gap(a: [usize; 4], b: [usize; 4]) -> usize {
    let gx = a[0].saturating_sub(b[2]).max(b[0].saturating_sub(a[2]));
    let gy = a[1].saturating_sub(b[3]).max(b[1].saturating_sub(a[3]));
    gx.max(gy)
}

fn to_box(id: u32, class: ObjectClass, b: [usize; 4]) -> ObjectBox {
    ObjectBox { id, class, bbox_xyxy_px: [b[0] as f32, b[1] as f32, b[2] as f32, b[3] as f32] }
}

/// Finds the agent, the debris and the goal in a flat-colour frame. Stateless:
/// [`PixelDetector::detect`] takes `&self`.
///
/// 1. **Colour labels.** Each pixel is matched against the palette ([`PixelDetectorConfig`]):
///    background and floor, agent (robot fill, outline, pupils), goal fills, and each debris
///    colour's fill and outline. A pixel matches a colour when every channel is within
///    `tolerance`; pixels that match nothing count as background.
/// 2. **Goal.** The goal colour with the most fill pixels (at least `min_area_px`); its box is
///    the bounding box of all its fill pixels (the agent may cut the zone in pieces), grown side
///    by side over the outline (while the line beyond has more outline-coloured pixels than
///    background ones). The goal's outline has a debris fill's colour: such pixels on that ring
///    are not debris, unless pixels of one debris colour lie on both sides of it across the ring
///    (a debris lying over the goal's edge).
/// 3. **Connected components** of agent pixels and of each debris colour (fill and outline
///    together), [`Connectivity::Eight`] by default: the non-anti-aliased rasteriser leaves thin
///    diagonal parts (rotated sticks, fingers, star points) joined only at corners.
/// 4. **Agent.** The largest agent component (at least `min_area_px`) and every agent component
///    within `agent_merge_gap` of it (pupils ringed by eye whites, which have the floor's
///    colour; finger pieces at low resolution), until nothing more is added.
/// 5. **Debris.** A debris colour's component is split where it holds two or more pieces of fill
///    (4-connected, at least `min_area_px`): touching debris of one colour keep their outlines
///    between their fills, and each pixel goes to the nearest piece through the component.
///    Debris whose fills overlap stay one box. Pieces under `min_area_px` are dropped; two
///    pieces of one colour that both touch the agent and together fit in `debris_max_extent`
///    are one debris the agent lies across. Debris of different colours are never joined.
///
/// Boxes are `[x_min, y_min, x_max + 1, y_max + 1]` of the pixels found, in the order agent,
/// debris (by box centre, left to right, then top to bottom), goal, with ids `0, 1..=n, n + 1`
/// as the simulator numbers them. An object not found is absent from the list;
/// [`TrackingDetector`] replaces such frames by the previous frame's boxes.
///
/// ```
/// use virl::{ObjectClass, PixelDetector};
/// let det = PixelDetector::default();
/// let (h, w) = (16, 16);
/// let mut frame = vec![255u8; h * w * 3]; // white floor
/// for y in 2..6 {
///     for x in 3..8 {
///         frame[(y * w + x) * 3..][..3].copy_from_slice(&[162, 163, 175]); // robot grey
///     }
/// }
/// let boxes = det.detect(&frame, h, w)?;
/// assert_eq!(boxes.len(), 1);
/// assert_eq!(boxes[0].class, ObjectClass::Agent);
/// assert_eq!(boxes[0].bbox_xyxy_px, [3.0, 2.0, 8.0, 6.0]);
/// # Ok::<(), virl::VirlError>(())
/// ```
#[derive(Debug, Clone)]
pub struct PixelDetector {
    cfg: PixelDetectorConfig,
    /// Every colour with its label, in matching order.
    table: Vec<(Rgb, u8)>,
}

impl Default for PixelDetector {
    fn default() -> Self {
        // The default palette is valid (checked by a unit test).
        Self::build(PixelDetectorConfig::default())
    }
}

impl PixelDetector {
    /// A detector for `cfg`. Fails when the palette is empty of agent colours, too long, has a
    /// colour of one role within `2 * tolerance` of a colour of another (a pixel could match
    /// both; a goal outline equal to a debris fill is allowed and handled), or when a fraction is
    /// negative or not finite.
    pub fn new(cfg: PixelDetectorConfig) -> Result<Self> {
        let entries = cfg.background.len() + cfg.agent.len() + 2 * cfg.debris.len() + cfg.goal.len();
        if cfg.agent.is_empty() {
            return Err(VirlError::config("detector palette has no agent colour"));
        }
        if entries > MAX_ENTRIES || cfg.goal.len() + 2 * cfg.debris.len() + GOAL0 as usize > 255 {
            return Err(VirlError::config(format!("detector palette has {entries} colours, at most {MAX_ENTRIES}")));
        }
        for (name, v) in [("agent_merge_gap", cfg.agent_merge_gap), ("debris_max_extent", cfg.debris_max_extent)] {
            if !v.is_finite() || v < 0.0 {
                return Err(VirlError::config(format!("{name} must be finite and >= 0, got {v}")));
            }
        }
        let det = Self::build(cfg);
        // Fill and outline of one debris colour are one role.
        let debris0 = GOAL0 + det.cfg.goal.len() as u8;
        let role = |l: u8| if l >= debris0 { debris0 + (l - debris0) / 2 } else { l };
        let t = &det.table;
        for (i, &(a, la)) in t.iter().enumerate() {
            for &(b, lb) in &t[i + 1..] {
                if role(la) != role(lb) && chebyshev(a, b) <= 2 * det.cfg.tolerance.min(127) {
                    return Err(VirlError::config(format!(
                        "detector colours {a:?} and {b:?} belong to different objects but are within twice the \
                         tolerance ({}) of each other",
                        det.cfg.tolerance
                    )));
                }
            }
        }
        Ok(det)
    }

    fn build(cfg: PixelDetectorConfig) -> Self {
        let goals = cfg.goal.len() as u8;
        let mut table: Vec<(Rgb, u8)> = Vec::new();
        table.extend(cfg.background.iter().map(|&c| (c, BG)));
        table.extend(cfg.agent.iter().map(|&c| (c, AGENT)));
        for (i, g) in cfg.goal.iter().enumerate() {
            table.push((g.fill, GOAL0 + i as u8));
        }
        for (i, d) in cfg.debris.iter().enumerate() {
            let fill = GOAL0 + goals + 2 * i as u8;
            table.push((d.fill, fill));
            table.push((d.outline, fill + 1));
        }
        Self { cfg, table }
    }

    /// The configuration.
    pub fn config(&self) -> &PixelDetectorConfig {
        &self.cfg
    }

    fn classify(&self, c: Rgb) -> u8 {
        let tol = self.cfg.tolerance;
        self.table.iter().find(|&&(p, _)| chebyshev(p, c) <= tol).map_or(UNKNOWN, |&(_, l)| l)
    }

    fn matches(&self, frame: &[u8], i: usize, c: Rgb) -> bool {
        chebyshev([frame[3 * i], frame[3 * i + 1], frame[3 * i + 2]], c) <= self.cfg.tolerance
    }

    /// The objects in a frame `frame_hw3` (`height x width x 3` bytes, row-major RGB): agent,
    /// debris left to right, goal. Objects not found are absent (an empty floor gives an empty
    /// list). A buffer of the wrong length, an empty frame or one of 2^32 - 2 pixels or more is
    /// [`VirlError::InvalidInput`].
    pub fn detect(&self, frame_hw3: &[u8], height: usize, width: usize) -> Result<Vec<ObjectBox>> {
        let n = height.checked_mul(width).filter(|&n| n > 0);
        let n = match n.and_then(|n| n.checked_mul(3)) {
            // Component ids are u32 (two values reserved).
            Some(bytes) if bytes == frame_hw3.len() && bytes / 3 < (u32::MAX - 1) as usize => bytes / 3,
            _ => {
                return Err(VirlError::input(format!(
                    "frame has {} bytes, expected {height} x {width} x 3 (non-empty)",
                    frame_hw3.len()
                )))
            }
        };
        let (w, h) = (width, height);
        let goals = self.cfg.goal.len();
        let debris0 = GOAL0 + goals as u8;

        // 1. Labels (frames are flat colours: remember the last colour seen).
        let mut labels = vec![UNKNOWN; n];
        let mut last: Option<(Rgb, u8)> = None;
        for (px, l) in frame_hw3.chunks_exact(3).zip(labels.iter_mut()) {
            let c = [px[0], px[1], px[2]];
            *l = match last {
                Some((lc, ll)) if lc == c => ll,
                _ => {
                    let ll = self.classify(c);
                    last = Some((c, ll));
                    ll
                }
            };
        }

        // 2. Goal: the colour with the most fill pixels, its box grown over its outline.
        let mut counts = vec![0usize; goals];
        let mut boxes = vec![[usize::MAX, usize::MAX, 0, 0]; goals];
        for (i, &l) in labels.iter().enumerate() {
            let g = l.wrapping_sub(GOAL0) as usize;
            if l >= GOAL0 && g < goals {
                counts[g] += 1;
                let (x, y) = (i % w, i / w);
                boxes[g] = union(boxes[g], [x, y, x + 1, y + 1]);
            }
        }
        let goal = (0..goals)
            .filter(|&g| counts[g] >= self.cfg.min_area_px.max(1))
            .max_by_key(|&g| (counts[g], std::cmp::Reverse(g)))
            .map(|g| {
                let fill = boxes[g];
                let outer = self.grow_over_outline(frame_hw3, &labels, w, h, fill, self.cfg.goal[g].outline);
                (g, fill, outer)
            });
        if let Some((g, fill, outer)) = goal {
            // Outline-coloured debris pixels on the ring are the goal's outline.
            let outline = self.cfg.goal[g].outline;
            for y in outer[1]..outer[3] {
                for x in outer[0]..outer[2] {
                    let inside = x >= fill[0] && x < fill[2] && y >= fill[1] && y < fill[3];
                    let i = y * w + x;
                    if !inside && labels[i] >= debris0 && self.matches(frame_hw3, i, outline) {
                        labels[i] = RING;
                    }
                }
            }
        }

        // A debris lying across the ring: a ring pixel with pixels of one debris colour on both
        // sides (across the ring's thickness) is that debris' fill again.
        if let Some((_, fill, outer)) = goal {
            let mut restore = Vec::new();
            for (i, &l) in labels.iter().enumerate() {
                if l != RING {
                    continue;
                }
                let (x, y) = (i % w, i / w);
                let across_rows = y < fill[1] || y >= fill[3];
                let across_cols = x < fill[0] || x >= fill[2];
                // The first pixel that is not ring, stepping (dx, dy) from (x, y).
                let beyond = |dx: isize, dy: isize| {
                    let (mut cx, mut cy) = (x as isize, y as isize);
                    loop {
                        cx += dx;
                        cy += dy;
                        if cx < outer[0] as isize - 1 || cy < outer[1] as isize - 1 || cx < 0 || cy < 0 {
                            return None;
                        }
                        let (ux, uy) = (cx as usize, cy as usize);
                        if ux >= w || uy >= h || ux > outer[2] || uy > outer[3] {
                            return None;
                        }
                        let l = labels[uy * w + ux];
                        if l != RING {
                            return (l >= debris0).then(|| (l - debris0) / 2);
                        }
                    }
                };
                let (a, b) = match (across_rows, across_cols) {
                    (true, false) => (beyond(0, -1), beyond(0, 1)),
                    (false, true) => (beyond(-1, 0), beyond(1, 0)),
                    _ => continue,
                };
                if let (Some(a), Some(b)) = (a, b) {
                    if a == b {
                        restore.push((i, debris0 + 2 * a));
                    }
                }
            }
            for (i, l) in restore {
                labels[i] = l;
            }
        }

        // 3. Connected components: agent pixels, and each debris colour's fill and outline.
        let group = |l: u8| if l >= debris0 { Some((l - debris0) / 2) } else { None };
        let eight = self.cfg.connectivity == Connectivity::Eight;
        let offsets: &'static [(isize, isize)] = if eight { &EIGHT } else { &EIGHT[4..] };
        let neighbours = |i: usize, offs: &'static [(isize, isize)]| {
            let (x, y) = ((i % w) as isize, (i / w) as isize);
            offs.iter().filter_map(move |&(dx, dy)| {
                let (nx, ny) = (x + dx, y + dy);
                (nx >= 0 && ny >= 0 && nx < w as isize && ny < h as isize).then(|| ny as usize * w + nx as usize)
            })
        };
        let mut comp = vec![NONE; n];
        let mut owner = vec![NONE; n];
        let mut agent_parts: Vec<Blob> = Vec::new();
        let mut debris: Vec<Blob> = Vec::new();
        let mut pixels: Vec<usize> = Vec::new();
        let mut stack: Vec<usize> = Vec::new();
        let mut queue: std::collections::VecDeque<usize> = std::collections::VecDeque::new();
        let min_area = self.cfg.min_area_px.max(1);
        let blob_of = |label: u8, px: &mut dyn Iterator<Item = usize>| {
            let mut b = Blob { label, area: 0, bbox: [usize::MAX, usize::MAX, 0, 0], touches_agent: false };
            for i in px {
                let (x, y) = (i % w, i / w);
                b.area += 1;
                b.bbox = union(b.bbox, [x, y, x + 1, y + 1]);
                b.touches_agent |= label != AGENT && neighbours(i, offsets).any(|j| labels[j] == AGENT);
            }
            b
        };
        for start in 0..n {
            let label = labels[start];
            let key = if label == AGENT { Some(u8::MAX) } else { group(label) };
            if comp[start] != NONE || key.is_none() {
                continue;
            }
            let same = |l: u8| if key == Some(u8::MAX) { l == AGENT } else { group(l) == key };
            // Flood the component, keeping its pixels.
            let id = start as u32;
            pixels.clear();
            comp[start] = id;
            stack.push(start);
            while let Some(i) = stack.pop() {
                pixels.push(i);
                for j in neighbours(i, offsets) {
                    if comp[j] == NONE && same(labels[j]) {
                        comp[j] = id;
                        stack.push(j);
                    }
                }
            }
            if label == AGENT {
                agent_parts.push(blob_of(AGENT, &mut pixels.iter().copied()));
                continue;
            }
            // Seeds: 4-connected pieces of fill at least `min_area` big (touching debris of one
            // colour keep an outline between their fills). Two or more seeds split the component:
            // every pixel goes to the seed it is nearest to, through the component.
            let fill = key.map_or(label, |g| debris0 + 2 * g);
            let mut seeds = 0u32;
            for &p in &pixels {
                if labels[p] != fill || owner[p] != NONE {
                    continue;
                }
                let mut piece = Vec::new();
                owner[p] = seeds;
                stack.push(p);
                while let Some(i) = stack.pop() {
                    piece.push(i);
                    for j in neighbours(i, &EIGHT[4..]) {
                        if owner[j] == NONE && labels[j] == fill && comp[j] == id {
                            owner[j] = seeds;
                            stack.push(j);
                        }
                    }
                }
                if piece.len() >= min_area {
                    seeds += 1;
                } else {
                    // Too small to be a debris of its own (a star point at low resolution): it
                    // goes to the nearest seed like the outline. u32::MAX - 1 marks it visited.
                    piece.iter().for_each(|&i| owner[i] = NONE - 1);
                }
            }
            if seeds <= 1 {
                debris.push(blob_of(label, &mut pixels.iter().copied()));
                continue;
            }
            pixels.iter().filter(|&&p| owner[p] < seeds).for_each(|&p| queue.push_back(p));
            for &p in &pixels {
                if owner[p] >= seeds {
                    owner[p] = NONE;
                }
            }
            while let Some(i) = queue.pop_front() {
                for j in neighbours(i, offsets) {
                    if owner[j] == NONE && comp[j] == id {
                        owner[j] = owner[i];
                        queue.push_back(j);
                    }
                }
            }
            for k in 0..seeds {
                debris.push(blob_of(fill, &mut pixels.iter().copied().filter(|&p| owner[p] == k)));
            }
        }

        // 4. Agent: the largest piece and everything near it.
        let side = w.max(h) as f32;
        let merge_gap = (self.cfg.agent_merge_gap * side).round() as usize;
        let mut agent: Option<Blob> = None;
        if let Some(big) =
            agent_parts.iter().enumerate().max_by_key(|(k, b)| (b.area, std::cmp::Reverse(*k))).map(|(k, _)| k)
        {
            if agent_parts[big].area >= self.cfg.min_area_px.max(1) {
                let mut a = agent_parts[big];
                let mut used = vec![false; agent_parts.len()];
                used[big] = true;
                let mut grew = true;
                while grew {
                    grew = false;
                    for (k, p) in agent_parts.iter().enumerate() {
                        if !used[k] && gap(a.bbox, p.bbox) <= merge_gap {
                            a.join(p);
                            used[k] = true;
                            grew = true;
                        }
                    }
                }
                agent = Some(a);
            }
        }

        // 5. Debris: big enough pieces; one debris cut in two by the agent is joined again.
        debris.retain(|b| b.area >= self.cfg.min_area_px.max(1));
        let max_extent = (self.cfg.debris_max_extent * side).ceil() as usize;
        'again: loop {
            for i in 0..debris.len() {
                for j in i + 1..debris.len() {
                    let (a, b) = (&debris[i], &debris[j]);
                    let u = union(a.bbox, b.bbox);
                    if (a.label - debris0) / 2 == (b.label - debris0) / 2
                        && a.touches_agent
                        && b.touches_agent
                        && (u[2] - u[0]).max(u[3] - u[1]) <= max_extent
                    {
                        let b = debris.swap_remove(j);
                        debris[i].join(&b);
                        continue 'again;
                    }
                }
            }
            break;
        }
        debris.sort_by_key(|b| (b.bbox[0] + b.bbox[2], b.bbox[1] + b.bbox[3], b.bbox[2], b.bbox[3]));

        let mut out = Vec::with_capacity(debris.len() + 2);
        if let Some(a) = agent {
            out.push(to_box(0, ObjectClass::Agent, a.bbox));
        }
        for (k, d) in debris.iter().enumerate() {
            out.push(to_box(1 + k as u32, ObjectClass::Debris, d.bbox));
        }
        if let Some((_, _, outer)) = goal {
            out.push(to_box(1 + debris.len() as u32, ObjectClass::Goal, outer));
        }
        Ok(out)
    }

    /// Grows the goal's fill box side by side while the line beyond has more outline-coloured
    /// pixels than background ones.
    fn grow_over_outline(
        &self,
        frame: &[u8],
        labels: &[u8],
        w: usize,
        h: usize,
        mut b: [usize; 4],
        outline: Rgb,
    ) -> [usize; 4] {
        // Counts (outline, background) pixels on row `y` for x in `xs`, or column `x` for y in `ys`.
        let tally = |pixels: &mut dyn Iterator<Item = usize>| {
            let (mut o, mut bg) = (0usize, 0usize);
            for i in pixels {
                if self.matches(frame, i, outline) {
                    o += 1;
                } else if labels[i] == BG || labels[i] == UNKNOWN {
                    bg += 1;
                }
            }
            o > bg
        };
        loop {
            let mut grew = false;
            if b[1] > 0 && tally(&mut (b[0]..b[2]).map(|x| (b[1] - 1) * w + x)) {
                b[1] -= 1;
                grew = true;
            }
            if b[3] < h && tally(&mut (b[0]..b[2]).map(|x| b[3] * w + x)) {
                b[3] += 1;
                grew = true;
            }
            if b[0] > 0 && tally(&mut (b[1]..b[3]).map(|y| y * w + b[0] - 1)) {
                b[0] -= 1;
                grew = true;
            }
            if b[2] < w && tally(&mut (b[1]..b[3]).map(|y| y * w + b[2])) {
                b[2] += 1;
                grew = true;
            }
            if !grew {
                return b;
            }
        }
    }
}

/// Why a frame was not accepted by [`TrackingDetector`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DetectionFailure {
    /// No agent was found.
    NoAgent,
    /// No goal was found.
    NoGoal,
    /// The number of debris differs from the expected count, or (without one) is lower than in
    /// the last accepted frame: debris merged, were hidden, or were cut in pieces.
    DebrisCount {
        /// The count the frame was checked against.
        expected: usize,
        /// The count detected.
        found: usize,
    },
}

/// What [`TrackingDetector::detect`] did with one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameStatus {
    /// The frame's own detection was accepted.
    Detected,
    /// Detection failed; the boxes are those of the last accepted frame.
    FellBack(DetectionFailure),
    /// Detection failed and no frame had been accepted yet; the boxes are this frame's own
    /// (incomplete) detection.
    NoHistory(DetectionFailure),
}

/// Boxes for one frame of a video, and where they came from.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackedBoxes {
    /// Agent, debris, goal (see [`PixelDetector::detect`]).
    pub boxes: Vec<ObjectBox>,
    /// Whether they are this frame's or the previous accepted frame's.
    pub status: FrameStatus,
}

/// Counts over the frames seen since the last [`TrackingDetector::reset`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TrackingStats {
    /// Frames given to [`TrackingDetector::detect`].
    pub frames: usize,
    /// Frames whose own detection was accepted.
    pub detected: usize,
    /// Frames that failed and got the previous accepted frame's boxes.
    pub fell_back: usize,
    /// Frames that failed before any frame was accepted.
    pub no_history: usize,
}

/// [`PixelDetector`] over a video, with the paper's fallback (appendix A.7: "we use the image
/// from the previous step when detection failure happens").
///
/// A frame **fails** when it has no agent, no goal, or the wrong number of debris: a count other
/// than [`TrackingDetector::with_expected_debris`]'s when one is set, otherwise fewer debris than
/// the last accepted frame (more are accepted: an object may come into view). A failed frame
/// gets the boxes of the last accepted frame, unchanged (ids included); failed frames never
/// become the reference. Call [`TrackingDetector::reset`] between videos.
///
/// ```
/// use virl::{FrameStatus, TrackingDetector};
/// let mut tracker = TrackingDetector::default();
/// let floor = vec![255u8; 8 * 8 * 3];
/// let out = tracker.detect(&floor, 8, 8)?; // nothing there, nothing before
/// assert!(matches!(out.status, FrameStatus::NoHistory(_)) && out.boxes.is_empty());
/// assert_eq!(tracker.stats().no_history, 1);
/// # Ok::<(), virl::VirlError>(())
/// ```
#[derive(Debug, Clone, Default)]
pub struct TrackingDetector {
    detector: PixelDetector,
    expected_debris: Option<usize>,
    previous: Option<Vec<ObjectBox>>,
    stats: TrackingStats,
}

impl TrackingDetector {
    /// Tracks with `detector`; the debris count is checked against the last accepted frame.
    pub fn new(detector: PixelDetector) -> Self {
        Self { detector, expected_debris: None, previous: None, stats: TrackingStats::default() }
    }

    /// Checks every frame against exactly `n` debris (the count is known, as in the simulator).
    pub fn with_expected_debris(mut self, n: usize) -> Self {
        self.expected_debris = Some(n);
        self
    }

    /// The wrapped detector.
    pub fn detector(&self) -> &PixelDetector {
        &self.detector
    }

    /// Counts since the last reset.
    pub fn stats(&self) -> TrackingStats {
        self.stats
    }

    /// Starts a new video: forgets the last accepted frame and zeroes the counts (the expected
    /// debris count, if set, is kept).
    pub fn reset(&mut self) {
        self.previous = None;
        self.stats = TrackingStats::default();
    }

    /// Why `boxes` fails, if it does.
    fn failure(&self, boxes: &[ObjectBox]) -> Option<DetectionFailure> {
        let count = |c: ObjectClass| boxes.iter().filter(|b| b.class == c).count();
        if count(ObjectClass::Agent) == 0 {
            return Some(DetectionFailure::NoAgent);
        }
        if count(ObjectClass::Goal) == 0 {
            return Some(DetectionFailure::NoGoal);
        }
        let found = count(ObjectClass::Debris);
        match self.expected_debris {
            Some(expected) if found != expected => Some(DetectionFailure::DebrisCount { expected, found }),
            Some(_) => None,
            None => {
                let prev = self.previous.as_ref()?.iter().filter(|b| b.class == ObjectClass::Debris).count();
                (found < prev).then_some(DetectionFailure::DebrisCount { expected: prev, found })
            }
        }
    }

    /// Boxes for the next frame of the video (same layout as [`PixelDetector::detect`]). An input
    /// error leaves the state unchanged.
    pub fn detect(&mut self, frame_hw3: &[u8], height: usize, width: usize) -> Result<TrackedBoxes> {
        let boxes = self.detector.detect(frame_hw3, height, width)?;
        self.stats.frames += 1;
        let Some(f) = self.failure(&boxes) else {
            self.stats.detected += 1;
            self.previous = Some(boxes.clone());
            return Ok(TrackedBoxes { boxes, status: FrameStatus::Detected });
        };
        if let Some(prev) = &self.previous {
            self.stats.fell_back += 1;
            return Ok(TrackedBoxes { boxes: prev.clone(), status: FrameStatus::FellBack(f) });
        }
        self.stats.no_history += 1;
        let status = FrameStatus::NoHistory(f);
        Ok(TrackedBoxes { boxes, status })
    }

    /// Resets, then tracks every frame of `frames_thw3` (`t x height x width x 3` bytes, as
    /// `demo_dataset::read_video` returns them); [`TrackingDetector::stats`] then describes
    /// this video.
    pub fn detect_video(&mut self, frames_thw3: &[u8], height: usize, width: usize) -> Result<Vec<TrackedBoxes>> {
        let frame = height.checked_mul(width).and_then(|n| n.checked_mul(3)).filter(|&n| n > 0);
        let frame = match frame {
            Some(f) if frames_thw3.len().is_multiple_of(f) => f,
            _ => {
                return Err(VirlError::input(format!(
                    "video has {} bytes, not a whole number of {height} x {width} x 3 frames",
                    frames_thw3.len()
                )))
            }
        };
        self.reset();
        frames_thw3.chunks_exact(frame).map(|f| self.detect(f, height, width)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_palette_is_valid() {
        let cfg = PixelDetectorConfig::default();
        assert!(PixelDetector::new(cfg.clone()).is_ok());
        let too_loose = PixelDetectorConfig { tolerance: 20, ..cfg };
        assert!(matches!(PixelDetector::new(too_loose), Err(VirlError::InvalidConfig(_))));
    }

    #[test]
    fn gap_between_boxes() {
        assert_eq!(gap([0, 0, 2, 2], [2, 0, 4, 2]), 0);
        assert_eq!(gap([0, 0, 2, 2], [5, 1, 6, 2]), 3);
        assert_eq!(gap([0, 0, 2, 2], [0, 9, 1, 10]), 7);
    }
}
