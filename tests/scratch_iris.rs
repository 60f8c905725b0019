use facereel::face::iris::{IrisModel, IrisPrecision};
#[test]
fn iris_speed() {
    let img = image::RgbImage::from_fn(1280, 720, |x, y| image::Rgb([(x % 251) as u8, (y % 241) as u8, ((x * y) % 239) as u8]));
    let (r, l) = (([600.0f32, 300.0], [620.0, 302.0]), ([720.0f32, 300.0], [740.0, 302.0]));
    for p in [IrisPrecision::Float, IrisPrecision::Int8] {
        let mut m = IrisModel::load(&IrisModel::path_for(p)).unwrap();
        for _ in 0..20 { m.predict_pair(&img, r, l).unwrap(); }
        let mut best = f64::MAX;
        for _ in 0..5 {
            let t = std::time::Instant::now();
            for _ in 0..100 { m.predict_pair(&img, r, l).unwrap(); }
            best = best.min(t.elapsed().as_secs_f64() * 10.0);
        }
        eprintln!("{p:?}: {best:.3} ms per pair");
    }
    // crop side 138 px at 720p: n = 3.
}
