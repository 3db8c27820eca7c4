//! Clothes, skin and hair for synthetic people.
//!
//! Tight garments are colour regions on the body mesh, decided per vertex on the
//! zero-shape T-pose (so they follow the body through shape and pose): a vertex's part
//! comes from its dominant skinning joint (torso, arm, leg, head, foot), and the garment
//! edges are heights and distances along the arm measured from the rest joints (hem,
//! waist, neckline, sleeve length, trouser length). Patterns (stripes, checks) are laid in
//! the same canonical coordinates, like a texture.
//!
//! Loose garments and hair volume are extra geometry, skinned with the body's transforms:
//! - a **skirt** (or a dress's skirt) is a flared tube hanging from the waist, wide enough
//!   at every height and angle to clear the shaped body's legs, skinned to the pelvis at
//!   the waist and progressively to the hips towards the hem (so it follows the legs);
//! - **hair volume** is a shell over the hair region, offset along the rest normals by
//!   its thickness and skinned like the scalp; long hair extends the shell over the back
//!   of the neck and the upper back.
//!
//! Anything that adds geometry beyond the body surface marks the image as `loose`.

use super::pose_sampler::normal;
use avatargen_body::skeleton::NUM_JOINTS;
use avatargen_geometry::raster::srgb_to_linear;
use avatargen_geometry::vec3::Vec3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

// SMPL joints used here.
const PELVIS: usize = 0;
const SPINE3: usize = 9;
const NECK: usize = 12;
const HEAD: usize = 15;
const L_HIP: usize = 1;
const R_HIP: usize = 2;
const L_KNEE: usize = 4;
const L_ANKLE: usize = 7;
const L_SHOULDER: usize = 16;
const L_WRIST: usize = 20;

/// What each body vertex is, for garment regions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Part {
    Torso,
    Neck,
    Head,
    Arm,
    Hand,
    Leg,
    Foot,
}

fn part_of(joint: usize) -> Part {
    match joint {
        0 | 3 | 6 | 9 | 13 | 14 => Part::Torso,
        12 => Part::Neck,
        15 => Part::Head,
        16..=19 => Part::Arm,
        20..=23 => Part::Hand,
        1 | 2 | 4 | 5 => Part::Leg,
        _ => Part::Foot,
    }
}

/// The zero-shape T-pose body, classified once.
pub struct BodyRegions {
    rest: Vec<[f32; 3]>,
    joints: Vec<[f32; 3]>,
    part: Vec<Part>,
    dominant: Vec<usize>,
    weights: Vec<[f32; NUM_JOINTS]>,
}

impl BodyRegions {
    pub fn new(
        rest: Vec<[f32; 3]>,
        joints: Vec<[f32; 3]>,
        weights: Vec<[f32; NUM_JOINTS]>,
    ) -> Self {
        let dominant: Vec<usize> = weights
            .iter()
            .map(|w| {
                (0..NUM_JOINTS)
                    .max_by(|&a, &b| w[a].total_cmp(&w[b]))
                    .unwrap_or(0)
            })
            .collect();
        let part = dominant.iter().map(|&j| part_of(j)).collect();
        BodyRegions {
            rest,
            joints,
            part,
            dominant,
            weights,
        }
    }

    pub fn weights(&self) -> &[[f32; NUM_JOINTS]] {
        &self.weights
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PatternKind {
    Solid,
    HorizontalStripes,
    VerticalStripes,
    Checks,
}

/// A fabric: two linear-RGB colours laid out by a pattern in canonical coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pattern {
    pub kind: PatternKind,
    pub primary: Vec3,
    pub secondary: Vec3,
    /// Stripe period, metres.
    pub period: f32,
}

impl Pattern {
    fn colour(&self, p: [f32; 3]) -> Vec3 {
        let band = |v: f32| ((v / self.period).floor() as i64).rem_euclid(2) == 1;
        let second = match self.kind {
            PatternKind::Solid => false,
            PatternKind::HorizontalStripes => band(p[1]),
            PatternKind::VerticalStripes => band(p[0] + 10.0),
            PatternKind::Checks => band(p[1]) ^ band(p[0] + 10.0),
        };
        if second {
            self.secondary
        } else {
            self.primary
        }
    }

    pub fn name(&self) -> &'static str {
        match self.kind {
            PatternKind::Solid => "solid",
            PatternKind::HorizontalStripes => "horizontal_stripes",
            PatternKind::VerticalStripes => "vertical_stripes",
            PatternKind::Checks => "checks",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sleeves {
    None,
    Short,
    ThreeQuarter,
    Long,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bottom {
    Trousers,
    Shorts,
    Skirt,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HairStyle {
    Bald,
    Cropped,
    Volume,
    Long,
}

/// Everything a person wears, in canonical units (metres from rest joints).
#[derive(Debug, Clone, PartialEq)]
pub struct Outfit {
    pub skin: Vec3,
    pub sleeves: Sleeves,
    /// Sleeve end, metres along the arm from the shoulder joint.
    pub sleeve_length: f32,
    /// Top hem height relative to the pelvis joint (negative: below it).
    pub top_hem: f32,
    /// Neckline depth below the neck joint at the front centre.
    pub neckline: f32,
    pub top: Pattern,
    pub bottom: Bottom,
    /// Waist height relative to the pelvis joint.
    pub waist: f32,
    /// Trousers/shorts: leg end height relative to the knee joint (trousers: ankle).
    pub leg_end: f32,
    /// Skirt length from the waist, metres, and flare (radians).
    pub skirt_length: f32,
    pub skirt_flare: f32,
    pub bottom_pattern: Pattern,
    /// A dress: top and skirt of one fabric.
    pub dress: bool,
    pub shoes: Vec3,
    pub hair: HairStyle,
    pub hair_colour: Vec3,
    /// Hairline height above the head joint at the front.
    pub hairline: f32,
    /// Shell thickness of voluminous and long hair, metres.
    pub hair_thickness: f32,
}

impl Outfit {
    /// Whether the person has geometry beyond the body surface.
    pub fn loose(&self) -> bool {
        self.bottom == Bottom::Skirt || matches!(self.hair, HairStyle::Volume | HairStyle::Long)
    }

    pub fn describe(&self) -> serde_json::Value {
        serde_json::json!({
            "top": if self.dress { "dress" } else { "top" },
            "sleeves": format!("{:?}", self.sleeves).to_lowercase(),
            "top_pattern": self.top.name(),
            "bottom": format!("{:?}", self.bottom).to_lowercase(),
            "bottom_pattern": self.bottom_pattern.name(),
            "hair": format!("{:?}", self.hair).to_lowercase(),
            "loose": self.loose(),
        })
    }
}

fn srgb(c: [u8; 3]) -> Vec3 {
    c.map(srgb_to_linear)
}

/// Skin tones from light to dark (sRGB).
const SKIN_TONES: [[u8; 3]; 8] = [
    [241, 194, 167],
    [224, 172, 138],
    [198, 145, 110],
    [176, 120, 88],
    [150, 98, 68],
    [120, 76, 52],
    [92, 58, 40],
    [66, 42, 30],
];

const HAIR_COLOURS: [[u8; 3]; 7] = [
    [24, 20, 18],
    [48, 34, 26],
    [86, 58, 38],
    [120, 62, 34],
    [196, 164, 108],
    [150, 148, 144],
    [70, 40, 30],
];

const SHOE_COLOURS: [[u8; 3]; 5] = [
    [20, 20, 22],
    [60, 40, 30],
    [235, 235, 230],
    [120, 90, 60],
    [30, 30, 60],
];

/// A garment colour: muted neutrals a third of the time, else a saturated hue.
fn fabric_colour(rng: &mut ChaCha8Rng) -> Vec3 {
    let hue = rng.gen::<f32>();
    let (sat, val) = if rng.gen_bool(0.35) {
        (rng.gen_range(0.0..0.15), rng.gen_range(0.1..0.95))
    } else {
        (rng.gen_range(0.35..0.85), rng.gen_range(0.25..0.9))
    };
    hsv_to_linear(hue, sat, val)
}

fn hsv_to_linear(h: f32, s: f32, v: f32) -> Vec3 {
    let i = (h * 6.0).floor();
    let f = h * 6.0 - i;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - f * s), v * (1.0 - (1.0 - f) * s));
    let rgb = match (i as i32).rem_euclid(6) {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    };
    rgb.map(|c| srgb_to_linear((c.clamp(0.0, 1.0) * 255.0).round() as u8))
}

fn pattern(rng: &mut ChaCha8Rng) -> Pattern {
    let primary = fabric_colour(rng);
    let kind = match rng.gen_range(0..10) {
        0..=5 => PatternKind::Solid,
        6 => PatternKind::HorizontalStripes,
        7 => PatternKind::VerticalStripes,
        _ => PatternKind::Checks,
    };
    // A contrasting second colour: white, black or another hue.
    let secondary = match rng.gen_range(0..3) {
        0 => srgb([238, 238, 232]),
        1 => srgb([22, 22, 26]),
        _ => fabric_colour(rng),
    };
    Pattern {
        kind,
        primary,
        secondary,
        period: rng.gen_range(0.04..0.12),
    }
}

fn pick<T: Copy>(rng: &mut ChaCha8Rng, items: &[T]) -> T {
    items[rng.gen_range(0..items.len())]
}

/// Draws an outfit. `loose_allowed` false forbids skirts, dresses and hair volume.
pub fn sample_outfit(rng: &mut ChaCha8Rng, loose_allowed: bool) -> Outfit {
    let skin = srgb(pick(rng, &SKIN_TONES));
    let dress = loose_allowed && rng.gen_bool(0.15);
    let sleeves = match rng.gen_range(0..10) {
        0..=1 => Sleeves::None,
        2..=5 => Sleeves::Short,
        6 => Sleeves::ThreeQuarter,
        _ => Sleeves::Long,
    };
    let sleeve_length = match sleeves {
        Sleeves::None => -0.02,
        Sleeves::Short => rng.gen_range(0.06..0.16),
        Sleeves::ThreeQuarter => rng.gen_range(0.28..0.38),
        Sleeves::Long => 1.0,
    };
    let top = pattern(rng);
    let bottom = if dress {
        Bottom::Skirt
    } else {
        match rng.gen_range(0..10) {
            0..=5 => Bottom::Trousers,
            6..=7 => Bottom::Shorts,
            _ if loose_allowed => Bottom::Skirt,
            _ => Bottom::Trousers,
        }
    };
    let waist = rng.gen_range(0.03..0.12);
    let bottom_pattern = if dress { top } else { pattern(rng) };
    let hair = match rng.gen_range(0..20) {
        0 => HairStyle::Bald,
        1..=7 => HairStyle::Cropped,
        8..=14 if loose_allowed => HairStyle::Volume,
        _ if loose_allowed => HairStyle::Long,
        _ => HairStyle::Cropped,
    };
    Outfit {
        skin,
        sleeves,
        sleeve_length,
        top_hem: if dress {
            waist
        } else {
            rng.gen_range(-0.08..0.08)
        },
        neckline: rng.gen_range(0.02..0.1),
        top,
        bottom,
        waist,
        leg_end: match bottom {
            Bottom::Trousers => rng.gen_range(0.0..0.05),
            _ => rng.gen_range(0.06..0.25),
        },
        skirt_length: rng.gen_range(0.3..0.8),
        skirt_flare: rng.gen_range(0.05..0.4),
        bottom_pattern,
        dress,
        shoes: srgb(pick(rng, &SHOE_COLOURS)),
        hair,
        hair_colour: srgb(pick(rng, &HAIR_COLOURS)),
        hairline: normal(rng, 0.095, 0.01) as f32,
        hair_thickness: rng.gen_range(0.008..0.025),
    }
}

/// Extra triangles in the body's rest space, with skinning weights and colours.
#[derive(Debug, Clone, Default)]
pub struct ExtraGeometry {
    pub rest: Vec<[f32; 3]>,
    pub weights: Vec<[f32; NUM_JOINTS]>,
    pub colours: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
}

impl ExtraGeometry {
    fn append(&mut self, other: ExtraGeometry) {
        let offset = self.rest.len() as u32;
        self.rest.extend(other.rest);
        self.weights.extend(other.weights);
        self.colours.extend(other.colours);
        self.triangles
            .extend(other.triangles.iter().map(|t| t.map(|i| i + offset)));
    }
}

/// A dressed body: a colour per body vertex and the extra geometry.
pub struct Dressed {
    pub colours: Vec<Vec3>,
    pub extra: ExtraGeometry,
}

/// Dresses a body. `shaped` are the rest (T-pose) vertices of this person's shape,
/// `shaped_joints` its rest joints, `faces` the body's triangles.
pub fn dress(
    regions: &BodyRegions,
    outfit: &Outfit,
    shaped: &[[f32; 3]],
    shaped_joints: &[[f32; 3]],
    faces: &[[u32; 3]],
) -> Dressed {
    let hair = hair_region(regions, outfit);
    let colours = (0..regions.rest.len())
        .map(|v| {
            if hair[v] {
                outfit.hair_colour
            } else {
                body_colour(regions, outfit, v)
            }
        })
        .collect();
    let mut extra = ExtraGeometry::default();
    if outfit.bottom == Bottom::Skirt {
        extra.append(skirt(regions, outfit, shaped, shaped_joints));
    }
    if matches!(outfit.hair, HairStyle::Volume | HairStyle::Long) {
        extra.append(shell(
            regions,
            &hair,
            shaped,
            faces,
            outfit.hair_thickness,
            outfit.hair_colour,
        ));
    }
    Dressed { colours, extra }
}

fn body_colour(r: &BodyRegions, o: &Outfit, v: usize) -> Vec3 {
    let p = r.rest[v];
    let j = &r.joints;
    let part = r.part[v];
    let y_pelvis = j[PELVIS][1];
    if part == Part::Foot || (part == Part::Leg && p[1] < j[L_ANKLE][1] + 0.02) {
        return o.shoes;
    }
    // Top: torso, neck below the neckline, arms up to the sleeve end.
    let arm_distance = p[0].abs() - j[L_SHOULDER][0].abs();
    let front = p[2] > j[NECK][2];
    let v_neck = o.neckline * (1.0 - p[0].abs() / 0.09).max(0.0);
    let neckline = j[NECK][1] - 0.02 - if front { v_neck } else { 0.0 };
    let covered_by_top = match part {
        Part::Torso | Part::Neck | Part::Leg => p[1] <= neckline && p[1] >= y_pelvis + o.top_hem,
        // Arms are horizontal in the T-pose: no neckline test there.
        Part::Arm => arm_distance <= o.sleeve_length,
        _ => false,
    } && !(part == Part::Arm && p[0].abs() > j[L_WRIST][0].abs() - 0.01);
    if covered_by_top {
        return o.top.colour(p);
    }
    let waist = y_pelvis + o.waist;
    let leg_end = match o.bottom {
        Bottom::Trousers => j[L_ANKLE][1] + o.leg_end,
        Bottom::Shorts => j[L_KNEE][1] + o.leg_end,
        // Under a skirt: briefs (hidden), bare legs.
        Bottom::Skirt => j[L_HIP][1].min(j[R_HIP][1]) - 0.08,
    };
    let covered_by_bottom =
        matches!(part, Part::Torso | Part::Leg) && p[1] <= waist && p[1] >= leg_end;
    if covered_by_bottom {
        return o.bottom_pattern.colour(p);
    }
    o.skin
}

/// Scalp (and, for long hair, the back of the neck and upper back) vertices.
fn hair_region(r: &BodyRegions, o: &Outfit) -> Vec<bool> {
    let j = &r.joints;
    let head = j[HEAD];
    let neck = j[NECK];
    let long_width = 0.1;
    (0..r.rest.len())
        .map(|v| {
            if o.hair == HairStyle::Bald {
                return false;
            }
            let p = r.rest[v];
            let (dy, dz) = (p[1] - head[1], p[2] - head[2]);
            let on_head = r.part[v] == Part::Head || (r.part[v] == Part::Neck && dz < -0.02);
            // The hairline runs from the forehead down to the nape.
            let t = ((dz + 0.02) / 0.06).clamp(0.0, 1.0);
            let back_line = if o.hair == HairStyle::Long {
                -0.16
            } else {
                -0.09
            };
            let line = back_line + (o.hairline - back_line) * t * t * (3.0 - 2.0 * t);
            let scalp = on_head && dy > line;
            let long = o.hair == HairStyle::Long
                && p[2] < neck[2] - 0.01
                && p[0].abs() < long_width
                && p[1] > j[SPINE3][1] - 0.05
                && matches!(r.dominant[v], 9 | 12 | 13 | 14 | 15);
            scalp || long
        })
        .collect()
}

/// A shell of the triangles inside `region`, pushed out along the rest normals.
fn shell(
    r: &BodyRegions,
    region: &[bool],
    shaped: &[[f32; 3]],
    faces: &[[u32; 3]],
    thickness: f32,
    colour: Vec3,
) -> ExtraGeometry {
    let mut normals = vec![[0.0f32; 3]; shaped.len()];
    for t in faces {
        let [a, b, c] = t.map(|i| shaped[i as usize]);
        let e1: [f32; 3] = std::array::from_fn(|k| b[k] - a[k]);
        let e2: [f32; 3] = std::array::from_fn(|k| c[k] - a[k]);
        let n = avatargen_geometry::vec3::cross(e1, e2);
        for &i in t {
            for k in 0..3 {
                normals[i as usize][k] += n[k];
            }
        }
    }
    let mut remap = vec![u32::MAX; shaped.len()];
    let mut out = ExtraGeometry::default();
    for t in faces
        .iter()
        .filter(|t| t.iter().all(|&i| region[i as usize]))
    {
        let mapped = t.map(|i| {
            let i = i as usize;
            if remap[i] == u32::MAX {
                remap[i] = out.rest.len() as u32;
                let n = avatargen_geometry::vec3::normalize(normals[i]);
                out.rest
                    .push(std::array::from_fn(|k| shaped[i][k] + n[k] * thickness));
                out.weights.push(r.weights[i]);
                out.colours.push(colour);
            }
            remap[i]
        });
        out.triangles.push(mapped);
    }
    out
}

/// Angular sectors and rings of the skirt tube.
const SKIRT_SECTORS: usize = 48;
const SKIRT_RINGS: usize = 14;

/// A flared tube from the waist that clears the shaped body's hips and legs.
fn skirt(r: &BodyRegions, o: &Outfit, shaped: &[[f32; 3]], joints: &[[f32; 3]]) -> ExtraGeometry {
    let top = joints[PELVIS][1] + o.waist;
    let hem = (top - o.skirt_length).max(joints[L_ANKLE][1] + 0.05);
    // The tube's axis: the centre of the body's cross-section at the waist.
    let waist_band: Vec<[f32; 3]> = shaped
        .iter()
        .zip(&r.part)
        .filter(|(p, part)| matches!(part, Part::Torso | Part::Leg) && (p[1] - top).abs() < 0.03)
        .map(|(p, _)| *p)
        .collect();
    let n = waist_band.len().max(1) as f32;
    let cx = waist_band.iter().map(|p| p[0]).sum::<f32>() / n;
    let cz = waist_band.iter().map(|p| p[2]).sum::<f32>() / n;
    let sector_of = |x: f32, z: f32| {
        let a = (x - cx).atan2(z - cz).rem_euclid(std::f32::consts::TAU);
        ((a / std::f32::consts::TAU * SKIRT_SECTORS as f32) as usize).min(SKIRT_SECTORS - 1)
    };
    // Body extent per ring and sector, cumulative from the waist down so the skirt never
    // narrows under the hips.
    let ring_y: Vec<f32> = (0..SKIRT_RINGS)
        .map(|i| top + (hem - top) * i as f32 / (SKIRT_RINGS - 1) as f32)
        .collect();
    let mut extent = vec![[0.0f32; SKIRT_SECTORS]; SKIRT_RINGS];
    for (p, part) in shaped.iter().zip(&r.part) {
        if !matches!(part, Part::Torso | Part::Leg | Part::Foot)
            || p[1] > top + 0.02
            || p[1] < hem - 0.05
        {
            continue;
        }
        let radius = (p[0] - cx).hypot(p[2] - cz);
        let s = sector_of(p[0], p[2]);
        for (ring, &y) in ring_y.iter().enumerate() {
            if p[1] >= y - 0.03 {
                for ds in [SKIRT_SECTORS - 1, 0, 1] {
                    let e = &mut extent[ring][(s + ds) % SKIRT_SECTORS];
                    *e = e.max(radius);
                }
            }
        }
    }
    let mut out = ExtraGeometry::default();
    let clearance = 0.015;
    for (ring, &y) in ring_y.iter().enumerate() {
        let drop = top - y;
        let along = if top > hem { drop / (top - hem) } else { 0.0 };
        for (s, body_extent) in extent[ring].iter().enumerate() {
            let angle = (s as f32 + 0.5) / SKIRT_SECTORS as f32 * std::f32::consts::TAU;
            let radius = body_extent + clearance + drop * o.skirt_flare.tan();
            let (sin, cos) = angle.sin_cos();
            out.rest.push([cx + radius * sin, y, cz + radius * cos]);
            // Pelvis at the waist, shared between the hips (by side) towards the hem.
            let mut w = [0.0f32; NUM_JOINTS];
            let to_legs = 0.85 * along.powf(0.8);
            let left = (0.5 + 0.75 * sin).clamp(0.0, 1.0);
            w[PELVIS] = 1.0 - to_legs;
            w[L_HIP] = to_legs * left;
            w[R_HIP] = to_legs * (1.0 - left);
            out.weights.push(w);
            out.colours.push(
                o.bottom_pattern
                    .colour([cx + radius * sin, y, cz + radius * cos]),
            );
        }
    }
    for ring in 0..SKIRT_RINGS - 1 {
        for s in 0..SKIRT_SECTORS {
            let a = (ring * SKIRT_SECTORS + s) as u32;
            let b = (ring * SKIRT_SECTORS + (s + 1) % SKIRT_SECTORS) as u32;
            let c = a + SKIRT_SECTORS as u32;
            let d = b + SKIRT_SECTORS as u32;
            out.triangles.push([a, c, b]);
            out.triangles.push([b, c, d]);
        }
    }
    out
}

/// Poses rest points with per-point skinning weights and the body's joint transforms
/// (row-major 4x4, rest → posed, scale and translation included).
pub fn skin_points(
    rest: &[[f32; 3]],
    weights: &[[f32; NUM_JOINTS]],
    transforms: &[[[f32; 4]; 4]],
) -> Vec<[f32; 3]> {
    rest.iter()
        .zip(weights)
        .map(|(p, w)| {
            let mut out = [0.0f32; 3];
            for (j, &wj) in w.iter().enumerate() {
                if wj == 0.0 {
                    continue;
                }
                let t = &transforms[j];
                for (k, o) in out.iter_mut().enumerate() {
                    *o += wj * (t[k][0] * p[0] + t[k][1] * p[1] + t[k][2] * p[2] + t[k][3]);
                }
            }
            out
        })
        .collect()
}
