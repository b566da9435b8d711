//! Criterion benchmarks of the VCDIFF codec on the LOD corpus (`../shared/models`).
//!
//! `cargo bench --bench vcdiff`. Throughput is bytes of *target* (decoded output) per second.
//! The side-by-side comparison with xdelta3 and oxidelta is `examples/vcdiff_compare.rs`.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use std::hint::black_box;
use std::path::Path;
use tower_delta::vcdiff::{DEFAULT_LEVEL, Encoder, decode};

fn lod(model: &str, name: &str) -> Vec<u8> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/models").join(model).join("dlod").join(name);
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn pairs() -> Vec<(&'static str, Vec<u8>, Vec<u8>)> {
    vec![
        ("bunny 030→100 (dissimilar)", lod("bunny", "lod030.x3d"), lod("bunny", "lod100.x3d")),
        ("bunny 090→100", lod("bunny", "lod090.x3d"), lod("bunny", "lod100.x3d")),
        ("suzanne 090→100", lod("suzanne", "lod090.x3d"), lod("suzanne", "lod100.x3d")),
        ("bunny 100→100 (identical)", lod("bunny", "lod100.x3d"), lod("bunny", "lod100.x3d")),
    ]
}

fn encode(c: &mut Criterion) {
    let mut group = c.benchmark_group("encode");
    group.sample_size(10);
    for (name, source, target) in pairs() {
        group.throughput(Throughput::Bytes(target.len() as u64));
        for level in [1u8, DEFAULT_LEVEL, 6] {
            let encoder = Encoder::new().level(level);
            group.bench_function(format!("{name} level {level}"), |b| {
                b.iter(|| encoder.encode(black_box(&source), black_box(&target)))
            });
        }
    }
    group.finish();
}

fn decode_bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("decode");
    for (name, source, target) in pairs() {
        // The default level's deltas: what a client of `Encoder::new()` decodes.
        let delta = Encoder::new().encode(&source, &target);
        group.throughput(Throughput::Bytes(target.len() as u64));
        group.bench_function(name, |b| b.iter(|| decode(black_box(&source), black_box(&delta))));
    }
    group.finish();
}

criterion_group!(benches, encode, decode_bench);
criterion_main!(benches);
