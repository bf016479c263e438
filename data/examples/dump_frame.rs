fn main() {
    let a: Vec<String> = std::env::args().collect();
    let root = std::path::Path::new(&a[1]);
    let t: usize = a[2].parse().unwrap();
    for cam in ["head", "hand_left", "hand_right"] {
        let p = root.join(format!("observations/9001/10001/videos/{cam}_color.mp4"));
        let f = &data::video::read_frames(&p, &[t]).unwrap()[0];
        image::RgbImage::from_raw(f.width, f.height, f.data.clone()).unwrap().save(format!("/tmp/{cam}_{t}.png")).unwrap();
    }
}
