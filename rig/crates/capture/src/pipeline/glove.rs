//! The glove stream of a capture: the hand model's datagrams decoded in step with simulated time,
//! a UDP receiver (with the glove emulator streaming to it, or a real MVN stream), or a receiver
//! that something else owns; each polled for the samples up to a frame-set's time.

use std::time::Instant;

use drivers::glove::codec::{Datagram, Reassembler};
use drivers::glove::emulator::{
    GloveEmulator, GloveEmulatorConfig, HandModelSource, MotionSource, sample_datagrams,
};
use drivers::glove::hands::{HandExtractor, PositionUnits};
use drivers::glove::{GloveReceiver, GloveSample, SourceFilter};

use super::settings::GloveInput;
use crate::{Error, Result};

/// A UDP receiver of the glove stream, and the emulator streaming to it when asked for.
pub(super) struct LiveGlove {
    _runtime: tokio::runtime::Runtime,
    _emulator: Option<GloveEmulator>,
    _receiver: GloveReceiver,
    samples: tokio::sync::broadcast::Receiver<GloveSample>,
    /// Host time of the capture's t = 0.
    origin: Instant,
}

/// The hand model decoded in step with simulated time, through the same codec as the stream.
pub(super) struct SteppedGlove {
    source: HandModelSource,
    config: GloveEmulatorConfig,
    reassembler: Reassembler,
    extractor: HandExtractor,
    counter: u32,
}

/// Where a capture's glove samples come from.
pub(super) enum Glove {
    Stepped(Box<SteppedGlove>),
    Live(Box<LiveGlove>),
    Subscribed {
        samples: tokio::sync::broadcast::Receiver<GloveSample>,
        origin: Instant,
    },
}

impl Glove {
    /// The glove `input` asks for (none for [`GloveInput::None`]); `origin` is the host time
    /// of the capture's t = 0.
    pub(super) fn open(input: GloveInput, origin: Instant) -> Result<Option<Self>> {
        Ok(match input {
            GloveInput::None => None,
            GloveInput::Stepped { source, rate_hz } => Some(Glove::stepped(source, rate_hz)),
            GloveInput::Emulated { source, rate_hz } => {
                Some(Glove::live(Some((source, rate_hz)), None, origin)?)
            }
            GloveInput::Receive {
                address,
                units,
                source,
            } => Some(Glove::live(None, Some((address, units, source)), origin)?),
            GloveInput::Subscribed(samples) => Some(Glove::Subscribed { samples, origin }),
        })
    }

    /// Decodes `source`'s datagrams at `rate_hz` in step with the capture's time.
    fn stepped(source: HandModelSource, rate_hz: f64) -> Self {
        let mut extractor = HandExtractor::new(PositionUnits::Metres);
        extractor.apply_scale_info(&source.scale_info(), 0);
        let config = GloveEmulatorConfig {
            rate_hz,
            ..GloveEmulatorConfig::to(([127, 0, 0, 1], 9).into())
        };
        Self::Stepped(Box::new(SteppedGlove {
            source,
            config,
            reassembler: Reassembler::default(),
            extractor,
            counter: 0,
        }))
    }

    /// A receiver on `listen` (default: a free loopback port), and the emulator streaming
    /// `emulate` to it when given.
    fn live(
        emulate: Option<(HandModelSource, f64)>,
        listen: Option<(std::net::SocketAddr, PositionUnits, SourceFilter)>,
        origin: Instant,
    ) -> Result<Self> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .map_err(Error::GloveIo)?;
        // The emulator's stream only (its port is known once it runs), or the rig file's host.
        let (address, units, filter) = listen.unwrap_or((
            ([127, 0, 0, 1], 0).into(),
            PositionUnits::Metres,
            SourceFilter::Only([127, 0, 0, 1].into()),
        ));
        let (receiver, emulator) = runtime
            .block_on(async {
                let receiver = GloveReceiver::bind(address, units, filter).await?;
                let emulator = match emulate {
                    Some((source, rate_hz)) => {
                        let config = GloveEmulatorConfig {
                            rate_hz,
                            ..GloveEmulatorConfig::to(receiver.local_address())
                        };
                        let emulator = GloveEmulator::start(config, Box::new(source)).await?;
                        receiver.set_source(SourceFilter::OnlyAddr(emulator.local_address()));
                        Some(emulator)
                    }
                    None => None,
                };
                std::io::Result::Ok((receiver, emulator))
            })
            .map_err(Error::GloveIo)?;
        let samples = receiver.subscribe();
        Ok(Self::Live(Box::new(LiveGlove {
            _runtime: runtime,
            _emulator: emulator,
            _receiver: receiver,
            samples,
            origin,
        })))
    }

    /// Samples up to and just past `t` (stepped), or what has arrived (live), with their times.
    pub(super) fn poll(&mut self, t: f64) -> Result<Vec<(f64, GloveSample)>> {
        let mut out = Vec::new();
        match self {
            Glove::Stepped(stepped) => {
                let SteppedGlove {
                    source,
                    config,
                    reassembler,
                    extractor,
                    counter,
                } = stepped.as_mut();
                while f64::from(*counter) / config.rate_hz <= t + 1.0 / config.rate_hz {
                    let time = f64::from(*counter) / config.rate_hz;
                    let frame = source.frame(time);
                    let time_code = (time * 1000.0) as u32;
                    for bytes in sample_datagrams(&frame, *counter, time_code, config) {
                        let Datagram::Pose { header, items } = Datagram::decode(&bytes)
                            .map_err(|source| Error::GloveDatagram { source })?
                        else {
                            continue;
                        };
                        if let Some(sample) = reassembler.push(header, items) {
                            let hands = extractor.extract(&sample)?;
                            out.push((
                                time,
                                GloveSample {
                                    sample_counter: *counter,
                                    time_code_ms: time_code,
                                    received: Instant::now(),
                                    right: hands.right,
                                    left: hands.left,
                                },
                            ));
                        }
                    }
                    *counter += 1;
                }
            }
            Glove::Live(live) => loop {
                match live.samples.try_recv() {
                    Ok(s) => out.push((
                        s.received
                            .saturating_duration_since(live.origin)
                            .as_secs_f64(),
                        s,
                    )),
                    Err(tokio::sync::broadcast::error::TryRecvError::Lagged(_)) => continue,
                    Err(_) => break,
                }
            },
            Glove::Subscribed { samples, origin } => loop {
                match samples.try_recv() {
                    Ok(s) => out.push((
                        s.received.saturating_duration_since(*origin).as_secs_f64(),
                        s,
                    )),
                    Err(tokio::sync::broadcast::error::TryRecvError::Lagged(_)) => continue,
                    Err(_) => break,
                }
            },
        }
        Ok(out)
    }
}
