//! Golden images: the renderer draws the same RGB, depth and segmentation as when the images were
//! blessed, within the tolerances a faster rasteriser may need (issue 22): RGB within 1 level in
//! 99.9% of pixels, depth within 1 mm where the segmentation agrees, and at most 0.1% of the
//! segmentation different, every difference at an edge.
//!
//! The views are `capstan_sim::reference_views`. After a deliberate change, bless new images with
//! `CAPSTAN_BLESS_GOLDEN=1 cargo test -p capstan-sim --test golden_frames`.

use std::path::PathBuf;

use capstan_sim::reference_views::{pick_close_view, reference_views};
use capstan_sim::render::Frame;
use capstan_sim::world::{SimParams, SimWorld};

/// The depth PNGs store 0.1 mm steps, so 6.5 m is the farthest depth they hold.
const DEPTH_STEP_M: f32 = 1e-4;

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

/// Every reference view, rendered.
fn views() -> Vec<(String, Frame)> {
    let views = reference_views(&SimParams::default()).expect("reference views");
    views.into_iter().map(|(name, mut world)| (name, world.render())).collect()
}

fn write_png(
    path: &std::path::Path,
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) {
    let file = std::fs::File::create(path).expect("create golden file");
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    encoder.set_color(color);
    encoder.set_depth(depth);
    encoder.write_header().and_then(|mut w| w.write_image_data(data)).expect("write golden file");
}

fn read_png(path: &std::path::Path) -> (u32, u32, Vec<u8>) {
    let file = std::fs::File::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}; bless with CAPSTAN_BLESS_GOLDEN=1", path.display()));
    let mut reader = png::Decoder::new(std::io::BufReader::new(file)).read_info().expect("golden PNG header");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("golden PNG data");
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

fn to_u16_be(values: impl Iterator<Item = u16>) -> Vec<u8> {
    values.flat_map(u16::to_be_bytes).collect()
}

fn from_u16_be(bytes: &[u8]) -> Vec<u16> {
    bytes.chunks_exact(2).map(|b| u16::from_be_bytes([b[0], b[1]])).collect()
}

#[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
fn depth_steps(frame: &Frame) -> Vec<u16> {
    frame.depth.depth_m.as_slice().iter().map(|d| (d / DEPTH_STEP_M).round().clamp(0.0, 65535.0) as u16).collect()
}

fn bless(name: &str, frame: &Frame) {
    let dir = golden_dir();
    std::fs::create_dir_all(&dir).expect("golden folder");
    let (w, h) = (frame.rgb.width(), frame.rgb.height());
    write_png(
        &dir.join(format!("{name}.rgb.png")),
        w,
        h,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        frame.rgb.as_slice(),
    );
    let depth = to_u16_be(depth_steps(frame).into_iter());
    write_png(&dir.join(format!("{name}.depth.png")), w, h, png::ColorType::Grayscale, png::BitDepth::Sixteen, &depth);
    let seg = to_u16_be(frame.segmentation.as_slice().iter().copied());
    write_png(&dir.join(format!("{name}.seg.png")), w, h, png::ColorType::Grayscale, png::BitDepth::Sixteen, &seg);
}

/// How a frame differs from its golden images.
#[derive(Debug, Default)]
struct Difference {
    pixels: usize,
    rgb_off_by_more_than_1: usize,
    rgb_different: usize,
    seg_different: usize,
    seg_different_off_edges: usize,
    depth_worst_m: f32,
}

fn compare(name: &str, frame: &Frame) -> Difference {
    let dir = golden_dir();
    let (w, h) = (frame.rgb.width() as usize, frame.rgb.height() as usize);
    let (gw, gh, rgb) = read_png(&dir.join(format!("{name}.rgb.png")));
    assert_eq!((gw as usize, gh as usize), (w, h), "{name}: image size");
    let seg = from_u16_be(&read_png(&dir.join(format!("{name}.seg.png"))).2);
    let depth = from_u16_be(&read_png(&dir.join(format!("{name}.depth.png"))).2);
    let now_depth = depth_steps(frame);
    let now_seg = frame.segmentation.as_slice();
    let mut d = Difference { pixels: w * h, ..Difference::default() };
    for (i, (a, b)) in frame.rgb.as_slice().chunks_exact(3).zip(rgb.chunks_exact(3)).enumerate() {
        let off = a.iter().zip(b).map(|(x, y)| x.abs_diff(*y)).max().unwrap_or(0);
        d.rgb_different += usize::from(off > 0);
        d.rgb_off_by_more_than_1 += usize::from(off > 1);
        if now_seg[i] != seg[i] {
            d.seg_different += 1;
            let (u, v) = (i % w, i / w);
            // An edge: the golden 3x3 neighbourhood holds more than one id.
            let edge = (v.saturating_sub(1)..(v + 2).min(h))
                .flat_map(|y| (u.saturating_sub(1)..(u + 2).min(w)).map(move |x| y * w + x))
                .any(|j| seg[j] != seg[i]);
            d.seg_different_off_edges += usize::from(!edge);
        } else {
            let off_m = f32::from(now_depth[i].abs_diff(depth[i])) * DEPTH_STEP_M;
            d.depth_worst_m = d.depth_worst_m.max(off_m);
        }
    }
    d
}

#[test]
fn frames_match_the_golden_images() {
    let blessing = std::env::var_os("CAPSTAN_BLESS_GOLDEN").is_some();
    let views = views();
    assert!(views.len() >= 15);
    let mut bit_exact = 0;
    for (name, frame) in &views {
        if blessing {
            bless(name, frame);
            continue;
        }
        let d = compare(name, frame);
        #[allow(clippy::cast_precision_loss)]
        let share = |n: usize| n as f64 / d.pixels as f64;
        assert!(share(d.rgb_off_by_more_than_1) <= 0.001, "{name}: RGB off by more than 1 level: {d:?}");
        assert!(d.depth_worst_m <= 1e-3, "{name}: depth off by more than 1 mm: {d:?}");
        assert!(share(d.seg_different) <= 0.001, "{name}: segmentation: {d:?}");
        assert_eq!(d.seg_different_off_edges, 0, "{name}: segmentation differs away from edges: {d:?}");
        bit_exact += usize::from(d.rgb_different == 0 && d.seg_different == 0 && d.depth_worst_m == 0.0);
    }
    eprintln!("{bit_exact} of {} golden views bit for bit", views.len());
}

#[test]
fn a_changed_image_fails_the_comparison() {
    // The comparison must see a real change: the pick view drawn with its first object gone.
    let (scene, close) = pick_close_view(0).expect("pick scene");
    let mut spec = scene.world_spec();
    spec.world_from_camera_start = close;
    let fewer: Vec<_> = scene.objects.iter().filter(|o| o.id != scene.target().id).cloned().collect();
    spec.objects = &fewer;
    if std::env::var_os("CAPSTAN_BLESS_GOLDEN").is_some() {
        return;
    }
    let d = compare("pick-0-close", &SimWorld::new(&spec, SimParams::default()).render());
    assert!(d.seg_different > d.pixels / 100, "{d:?}");
    assert!(d.seg_different_off_edges > 0, "{d:?}");
}
