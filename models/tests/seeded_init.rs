//! `nn::init_seeded` against another thread building models at the same time. Its own test
//! binary: the guarantee holds when every random draw of the process goes through
//! `init_seeded`, and the library's unit tests, run in parallel in one process, draw from burn's
//! process-wide generator directly (one of 50 builds differed in a CI run while they ran beside
//! it).

use burn::backend::Flex;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};

fn weights(l: &Linear<Flex>) -> Vec<f32> {
    l.weight.val().into_data().into_vec::<f32>().expect("f32 weights")
}

#[test]
fn seeded_init_is_reproducible_while_another_thread_draws() {
    let dev = Default::default();
    let build = |seed| models::nn::init_seeded(&dev, seed, || LinearConfig::new(64, 64).init::<Flex>(&dev));
    let stop = std::sync::atomic::AtomicBool::new(false);
    // Drawn while the other thread builds seed-3 models; compared once it has stopped.
    let (runs, other) = std::thread::scope(|s| {
        s.spawn(|| {
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let _ = build(3).num_params();
            }
        });
        let runs: Vec<Vec<f32>> = (0..50).map(|_| weights(&build(7))).collect();
        let other = weights(&build(8));
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        (runs, other)
    });
    let same = runs.iter().filter(|r| **r == runs[0]).count();
    assert_eq!(same, runs.len(), "seed 7 drew other weights in {} of {} builds", runs.len() - same, runs.len());
    assert_ne!(other, runs[0]);
}
