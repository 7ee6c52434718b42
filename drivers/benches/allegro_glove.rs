//! The Allegro PD cycle and the glove datagram decode, per call.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use drivers::allegro::codec::HandProfile;
use drivers::allegro::driver::{HandConfig, PdController};
use drivers::glove::codec::{Datagram, Reassembler};
use drivers::glove::emulator::{
    GloveEmulatorConfig, HandModelSource, MotionSource, sample_datagrams,
};
use drivers::glove::hands::{HandExtractor, PositionUnits};
use retarget::robots::{AllegroJoints, HandSide};

fn pd_cycle(c: &mut Criterion) {
    let mut pd = PdController::new(HandConfig::default_for(HandSide::Right), HandProfile::v4());
    let targets = AllegroJoints::home().0;
    let mut counts = [0i16; 16];
    let mut k = 0i16;
    c.bench_function("allegro_pd_cycle", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            counts[0] = k % 100;
            pd.update(black_box(&counts), black_box(&targets))
        })
    });
}

fn glove(c: &mut Criterion) {
    let config = GloveEmulatorConfig::to(([127, 0, 0, 1], 9763).into());
    let frame = HandModelSource::default().frame(0.3);
    let datagrams = sample_datagrams(&frame, 1, 0, &config);
    c.bench_function("glove_decode_datagram", |b| {
        b.iter(|| Datagram::decode(black_box(&datagrams[0])))
    });
    let mut extractor = HandExtractor::new(PositionUnits::Metres);
    extractor.apply_scale_info(&HandModelSource::default().scale_info(), 0);
    c.bench_function("glove_sample_to_hands", |b| {
        b.iter(|| {
            let mut r = Reassembler::default();
            let mut sample = None;
            for d in &datagrams {
                if let Ok(Datagram::Pose { header, items }) = Datagram::decode(d) {
                    sample = r.push(header, items);
                }
            }
            sample.map(|s| extractor.extract(&s))
        })
    });
}

criterion_group!(benches, pd_cycle, glove);
criterion_main!(benches);
