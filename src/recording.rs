//! MCAP recordings of a mission's bus (issue 8, DESIGN 5.7): what `navstack run` writes as `run.mcap`
//! and `navstack record` writes from outside.
//!
//! Each key gets two channels:
//! - topic `<key>`, message encoding `json`, with the JSON Schema of its message type (schema encoding
//!   `jsonschema`, named after the type; `schemas/` holds the same): the message as `navstack echo`'s
//!   `msg`, so that Foxglove (or Lichtblick) opens the file with every field visible;
//! - topic `raw/<key>`, message encoding [`RAW_ENCODING`], no schema: the payload exactly as it was
//!   published and its attachment (the origin), for replay. A message's data is the attachment's length
//!   (u32, little-endian), the attachment, then the payload.
//!
//! A third kind of channel, topic [`crate::scene::TOPIC`], holds the mission drawn for Foxglove's 3D
//! panel in its own schema (`foxglove.SceneUpdate`): vehicles, estimates with their error ellipses, the
//! beacon's path, pings ([`crate::scene`]).
//!
//! The file's metadata says what it holds: record `navstack.run` (what `navstack run` recorded: the
//! mission file as run, the seed, the clock and time scale), written first, and `navstack.recording`
//! (the recording's wall time), written last. `navstack report` scores a recording from them alone.
//!
//! A payload that does not decode is kept on its raw channel only, and counted. Log and publish times
//! are the message's own header time (mission time in simulation, Unix time in the field; a message
//! without a header gets the latest header time seen), so a viewer's timeline is the mission's.
//! Samples are queued by Zenoh's callback and written by a thread of the recording's own, without
//! bound: a recording loses nothing, and its writing never holds up the bus.

use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{mpsc, Arc};

use anyhow::Context;

/// The raw channels' message encoding: an attachment length (u32 LE), the attachment, the payload.
pub const RAW_ENCODING: &str = "navstack-raw";

/// The prefix of the raw channels' topics.
pub const RAW_PREFIX: &str = "raw/";

/// The name of the metadata record that describes the run ([`RunInfo`]).
pub const RUN_METADATA: &str = "navstack.run";

/// The name of the metadata record written when the recording ends: `wall_time_s`, how long it lasted.
pub const RECORDING_METADATA: &str = "navstack.recording";

/// What a recording says about the run it holds (metadata [`RUN_METADATA`]).
#[derive(Clone, Debug, PartialEq)]
pub struct RunInfo {
    /// The mission's name (the file's `name`, or the name it was given without one).
    pub name: String,
    /// The mission file as the processes read it (TOML).
    pub mission_toml: String,
    /// The seed the run used (the mission's or `--seed`).
    pub seed: u64,
    /// `lockstep` or `wall`.
    pub clock: String,
    /// The wall clock's time scale (1 in lockstep).
    pub time_scale: f64,
}

impl RunInfo {
    fn to_metadata(&self) -> mcap::records::Metadata {
        mcap::records::Metadata {
            name: RUN_METADATA.to_owned(),
            metadata: BTreeMap::from([
                ("mission".to_owned(), self.name.clone()),
                ("mission_toml".to_owned(), self.mission_toml.clone()),
                ("seed".to_owned(), self.seed.to_string()),
                ("clock".to_owned(), self.clock.clone()),
                ("time_scale".to_owned(), self.time_scale.to_string()),
                ("navstack".to_owned(), env!("CARGO_PKG_VERSION").to_owned()),
            ]),
        }
    }

    fn from_metadata(m: &BTreeMap<String, String>) -> anyhow::Result<Self> {
        let field = |name: &str| {
            m.get(name)
                .with_context(|| format!("metadata `{RUN_METADATA}` has no `{name}`"))
        };
        Ok(Self {
            name: field("mission")?.clone(),
            mission_toml: field("mission_toml")?.clone(),
            seed: field("seed")?
                .parse()
                .with_context(|| format!("metadata `{RUN_METADATA}`: `seed`"))?,
            clock: field("clock")?.clone(),
            time_scale: field("time_scale")?
                .parse()
                .with_context(|| format!("metadata `{RUN_METADATA}`: `time_scale`"))?,
        })
    }
}

/// The metadata of a recording: the run it holds, if it says, and how long the recording lasted (wall
/// time, s), if it ended properly (what a file cut short holds up to where it ends).
pub fn metadata(bytes: &[u8]) -> anyhow::Result<(Option<RunInfo>, Option<f64>)> {
    let mut run = None;
    let mut wall_time_s = None;
    let reader = mcap::read::LinearReader::new_with_options(
        bytes,
        mcap::read::Options::IgnoreEndMagic.into(),
    )
    .context("reading the MCAP file")?;
    // The run's metadata comes first and the recording's last: a file cut short has the one only.
    for record in reader {
        let Ok(record) = record else { break };
        if let mcap::records::Record::Metadata(m) = record {
            match m.name.as_str() {
                RUN_METADATA => run = Some(RunInfo::from_metadata(&m.metadata)?),
                RECORDING_METADATA => {
                    wall_time_s = m.metadata.get("wall_time_s").and_then(|t| t.parse().ok());
                }
                _ => {}
            }
        }
    }
    Ok((run, wall_time_s))
}

/// One sample as the bus delivered it.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Sample {
    /// Its key expression.
    pub key: String,
    /// Its payload.
    pub payload: Vec<u8>,
    /// Its attachment, if it had one.
    pub attachment: Option<Vec<u8>>,
}

/// What a finished recording holds.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Summary {
    /// Where it is.
    pub path: PathBuf,
    /// Samples recorded (each on its JSON channel and its raw one, or its raw one only).
    pub samples: u64,
    /// Samples whose payload did not decode (on their raw channel only).
    pub undecodable: u64,
    /// Keys recorded.
    pub keys: u64,
    /// The file's size (bytes).
    pub bytes: u64,
}

/// Writes samples into an MCAP file, two channels per key.
pub struct Writer<W: Write + Seek> {
    mcap: mcap::Writer<W>,
    schemas: BTreeMap<&'static str, Vec<u8>>,
    schema_ids: BTreeMap<&'static str, u16>,
    /// Per key: the JSON channel (0 when the key has no JSON form) and the raw one.
    channels: BTreeMap<String, (Option<u16>, u16)>,
    sequences: BTreeMap<u16, u32>,
    last_t_ns: u64,
    samples: u64,
    undecodable: u64,
    scene: crate::scene::Scene,
    scene_channel: Option<u16>,
}

impl<W: Write + Seek> Writer<W> {
    /// A recording into `out`.
    pub fn new(out: W) -> anyhow::Result<Self> {
        let mcap = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("navstack ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            // In the recording's thread, at its low priority: not in a pool of threads (the mcap
            // crate's default, one per core) that competes with the run's processes.
            .compression_threads(0)
            .create(out)
            .context("starting the MCAP file")?;
        let schemas = wire::json::schemas()
            .into_iter()
            .map(|(name, schema)| {
                let text = serde_json::to_vec(&schema).expect("a schema is JSON");
                (name, text)
            })
            .collect();
        Ok(Self {
            mcap,
            schemas,
            schema_ids: BTreeMap::new(),
            channels: BTreeMap::new(),
            sequences: BTreeMap::new(),
            last_t_ns: 0,
            samples: 0,
            undecodable: 0,
            scene: crate::scene::Scene::default(),
            scene_channel: None,
        })
    }

    fn channels_of(
        &mut self,
        key: &str,
        type_name: Option<&'static str>,
    ) -> anyhow::Result<(Option<u16>, u16)> {
        if let Some(c) = self.channels.get(key) {
            return Ok(*c);
        }
        let metadata =
            BTreeMap::from([("wire_version".to_owned(), wire::WIRE_VERSION.to_string())]);
        let json = match type_name.and_then(|t| self.schemas.get(t).map(|s| (t, s))) {
            Some((name, schema)) => {
                let schema_id = match self.schema_ids.get(name) {
                    Some(id) => *id,
                    None => {
                        let id = self.mcap.add_schema(name, "jsonschema", schema)?;
                        self.schema_ids.insert(name, id);
                        id
                    }
                };
                Some(self.mcap.add_channel(schema_id, key, "json", &metadata)?)
            }
            None => None,
        };
        let raw =
            self.mcap
                .add_channel(0, &format!("{RAW_PREFIX}{key}"), RAW_ENCODING, &metadata)?;
        self.channels.insert(key.to_owned(), (json, raw));
        Ok((json, raw))
    }

    fn write_on(&mut self, channel_id: u16, t_ns: u64, data: &[u8]) -> anyhow::Result<()> {
        let sequence = self.sequences.entry(channel_id).or_insert(0);
        *sequence = sequence.wrapping_add(1);
        self.mcap.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: *sequence,
                log_time: t_ns,
                publish_time: t_ns,
            },
            data,
        )?;
        Ok(())
    }

    /// Says what run the file holds (written where the messages are so far: call it first).
    pub fn write_run_info(&mut self, info: &RunInfo) -> anyhow::Result<()> {
        self.mcap.write_metadata(&info.to_metadata())?;
        Ok(())
    }

    /// Says how long the recording lasted (wall time), before [`Writer::finish`].
    pub fn write_wall_time(&mut self, wall_time_s: f64) -> anyhow::Result<()> {
        self.mcap.write_metadata(&mcap::records::Metadata {
            name: RECORDING_METADATA.to_owned(),
            metadata: BTreeMap::from([("wall_time_s".to_owned(), wall_time_s.to_string())]),
        })?;
        Ok(())
    }

    /// Writes the scene update a message brings, if any.
    fn draw(&mut self, key: &str, json: &serde_json::Value) -> anyhow::Result<()> {
        let Some(parsed) = wire::json::mission_of(key).and_then(|m| wire::keys::parse(m, key))
        else {
            return Ok(());
        };
        let Some((t_ns, update)) = self.scene.on_message(&parsed, json) else {
            return Ok(());
        };
        let channel = match self.scene_channel {
            Some(c) => c,
            None => {
                let schema = self.mcap.add_schema(
                    crate::scene::SCHEMA_NAME,
                    "jsonschema",
                    crate::scene::SCHEMA.as_bytes(),
                )?;
                let c =
                    self.mcap
                        .add_channel(schema, crate::scene::TOPIC, "json", &BTreeMap::new())?;
                self.scene_channel = Some(c);
                c
            }
        };
        let text = serde_json::to_vec(&update).expect("a scene update's JSON");
        self.write_on(channel, t_ns, &text)
    }

    /// Records one sample.
    pub fn write(&mut self, sample: &Sample) -> anyhow::Result<()> {
        let decoded = wire::json::decode_json(&sample.key, &sample.payload);
        let type_name = match &decoded {
            Ok(d) => Some(d.type_name),
            Err(_) => wire::json::type_of_key(&sample.key),
        };
        let (json, raw) = self.channels_of(&sample.key, type_name)?;
        let t_ns = match &decoded {
            Ok(d) => d.t_ns.unwrap_or(self.last_t_ns),
            Err(_) => self.last_t_ns,
        };
        self.last_t_ns = self.last_t_ns.max(t_ns);
        match (&decoded, json) {
            (Ok(d), Some(channel)) => {
                let text = serde_json::to_vec(&d.json).expect("a message's JSON");
                self.write_on(channel, t_ns, &text)?;
                self.draw(&sample.key, &d.json)?;
            }
            _ => self.undecodable += 1,
        }
        let attachment = sample.attachment.as_deref().unwrap_or_default();
        let mut data = Vec::with_capacity(4 + attachment.len() + sample.payload.len());
        data.extend_from_slice(&(attachment.len() as u32).to_le_bytes());
        data.extend_from_slice(attachment);
        data.extend_from_slice(&sample.payload);
        self.write_on(raw, t_ns, &data)?;
        self.samples += 1;
        Ok(())
    }

    /// Ends the file (its summary and index); returns what it holds, less the path and size.
    pub fn finish(mut self) -> anyhow::Result<Summary> {
        self.mcap.finish().context("ending the MCAP file")?;
        Ok(Summary {
            path: PathBuf::new(),
            samples: self.samples,
            undecodable: self.undecodable,
            keys: self.channels.len() as u64,
            bytes: 0,
        })
    }
}

/// The raw samples of a recording, in the order they were recorded.
pub fn raw_samples(bytes: &[u8]) -> anyhow::Result<Vec<(u64, Sample)>> {
    match raw_samples_lenient(bytes) {
        (samples, None) => Ok(samples),
        (_, Some(e)) => Err(e),
    }
}

/// The raw samples of a recording, in the order they were recorded, and why it ends early if it does
/// (a file cut short: its recorder killed, the disk full): then the samples before are given.
pub fn raw_samples_lenient(bytes: &[u8]) -> (Vec<(u64, Sample)>, Option<anyhow::Error>) {
    let mut out = Vec::new();
    let stream = match mcap::MessageStream::new_with_options(
        bytes,
        mcap::read::Options::IgnoreEndMagic.into(),
    ) {
        Ok(stream) => stream,
        Err(e) => {
            return (
                out,
                Some(anyhow::Error::new(e).context("reading the MCAP file")),
            )
        }
    };
    for message in stream {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                let e = anyhow::Error::new(e).context(format!(
                    "reading the MCAP file (it ends early, after {} raw sample(s))",
                    out.len()
                ));
                return (out, Some(e));
            }
        };
        if message.channel.message_encoding != RAW_ENCODING {
            continue;
        }
        match raw_sample(&message.channel.topic, &message.data) {
            Ok(sample) => out.push((message.log_time, sample)),
            Err(e) => return (out, Some(e)),
        }
    }
    (out, None)
}

fn raw_sample(topic: &str, data: &[u8]) -> anyhow::Result<Sample> {
    let key = topic
        .strip_prefix(RAW_PREFIX)
        .with_context(|| format!("raw channel `{topic}` without the `raw/` prefix"))?
        .to_owned();
    let len = data
        .get(..4)
        .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")) as usize)
        .with_context(|| format!("a raw message on `{key}` shorter than its length field"))?;
    let attachment = data
        .get(4..4 + len)
        .with_context(|| format!("a raw message on `{key}` shorter than its attachment"))?;
    Ok(Sample {
        payload: data[4 + len..].to_vec(),
        attachment: (len > 0).then(|| attachment.to_vec()),
        key,
    })
}

/// Gives the calling thread the lowest CPU priority (nice 19): a recording decodes, draws and
/// compresses everything the run sends, and on a busy machine that must not take the processes' CPU
/// (measured: 0.25 s of a 2.5 s run on 2 cores). It catches up when they wait, from its queue, which
/// has no bound; what is left when the run ends, it writes then.
fn lower_priority() {
    // SAFETY: plain system calls on this thread's own id. On Linux a thread is a task of its own, and
    // PRIO_PROCESS with a thread id sets that thread's nice value alone.
    let failed = unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, 19) != 0
    };
    if failed {
        tracing::debug!(
            "could not lower the recording thread's priority: {}",
            std::io::Error::last_os_error()
        );
    }
}

/// How long the recording's thread lets samples gather before it writes them. It bounds how far the
/// file lags the bus, and what finishing a recording waits for beyond the writing.
const WRITE_PAUSE: std::time::Duration = std::time::Duration::from_millis(10);

/// A recording in progress of a session's samples on some key expressions, written to a file by a
/// thread of its own.
pub struct Recording {
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    tx: mpsc::Sender<Sample>,
    thread: std::thread::JoinHandle<anyhow::Result<Summary>>,
    path: PathBuf,
    /// Notified when a mission's `sim/stop` is recorded.
    stop: Arc<tokio::sync::Notify>,
    /// When the latest sample came (ns after `started`).
    latest_ns: Arc<AtomicU64>,
    started: std::time::Instant,
}

impl Recording {
    /// Starts recording `session`'s samples on `key_exprs` into `path`, saying it holds `run` if given.
    pub async fn start(
        session: &zenoh::Session,
        key_exprs: &[String],
        path: &Path,
        run: Option<&RunInfo>,
    ) -> anyhow::Result<Self> {
        let file = std::fs::File::create(path)
            .with_context(|| format!("creating `{}`", path.display()))?;
        let mut writer = Writer::new(BufWriter::new(file))?;
        if let Some(run) = run {
            writer.write_run_info(run)?;
        }
        let started = std::time::Instant::now();
        let (tx, rx) = mpsc::channel::<Sample>();
        let shown = path.display().to_string();
        let thread = std::thread::Builder::new()
            .name("recording".into())
            .spawn(move || {
                lower_priority();
                // Woken by the first sample after a pause, it lets the samples of the next
                // WRITE_PAUSE gather before it writes them: a wake-up every few milliseconds rather
                // than one a sample (a thread waiting on the channel is woken by every send; one
                // that sleeps is not). Dropping every sender ends the loop once all are written.
                while let Ok(first) = rx.recv() {
                    std::thread::sleep(WRITE_PAUSE);
                    for sample in std::iter::once(first).chain(rx.try_iter()) {
                        writer
                            .write(&sample)
                            .with_context(|| format!("writing `{shown}`"))?;
                    }
                }
                writer.write_wall_time(started.elapsed().as_secs_f64())?;
                writer.finish()
            })
            .context("starting the recording's thread")?;
        let mut subscribers = Vec::new();
        let stop = Arc::new(tokio::sync::Notify::new());
        let latest_ns = Arc::new(AtomicU64::new(0));
        for key in key_exprs {
            let tx = tx.clone();
            let stop = stop.clone();
            let latest_ns = latest_ns.clone();
            subscribers.push(
                session
                    .declare_subscriber(key.clone())
                    .callback(move |sample| {
                        let key = sample.key_expr().as_str();
                        latest_ns.store(started.elapsed().as_nanos() as u64, Ordering::Relaxed);
                        if key.ends_with("/sim/stop") && wire::json::type_of_key(key).is_some() {
                            stop.notify_one();
                        }
                        // Fails only once the recording has ended.
                        let _ = tx.send(Sample {
                            key: key.to_owned(),
                            payload: sample.payload().to_bytes().into_owned(),
                            attachment: sample.attachment().map(|a| a.to_bytes().into_owned()),
                        });
                    })
                    .await
                    .map_err(|e| anyhow::anyhow!("subscribing to `{key}` to record it: {e}"))?,
            );
        }
        Ok(Self {
            subscribers,
            tx,
            thread,
            path: path.to_owned(),
            stop,
            latest_ns,
            started,
        })
    }

    /// Returns once the recording has seen a mission's `sim/stop` (at once if it has already).
    pub async fn stopped(&self) {
        self.stop.notified().await;
    }

    /// Waits until no sample has come for `quiet`, at most `at_most`: what the publishers sent last
    /// (their final statuses, as they exit) is still on its way when they are seen to have exited.
    pub async fn settle(&self, quiet: std::time::Duration, at_most: std::time::Duration) {
        let deadline = tokio::time::Instant::now() + at_most;
        loop {
            let latest = std::time::Duration::from_nanos(self.latest_ns.load(Ordering::Relaxed));
            let since = self.started.elapsed().saturating_sub(latest);
            if since >= quiet || tokio::time::Instant::now() >= deadline {
                return;
            }
            tokio::time::sleep((quiet - since).min(quiet)).await;
        }
    }

    /// Stops recording and ends the file.
    pub fn finish(self) -> anyhow::Result<Summary> {
        drop(self.subscribers);
        drop(self.tx);
        let mut summary = self
            .thread
            .join()
            .map_err(|_| anyhow::anyhow!("the recording's thread panicked"))??;
        summary.bytes = std::fs::metadata(&self.path).map(|m| m.len()).unwrap_or(0);
        summary.path = self.path;
        Ok(summary)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wire::nav::Estimate;
    use wire::origin::Origin;
    use wire::{encode, Header};

    #[test]
    fn a_recording_holds_the_json_and_the_exact_bytes_of_every_sample() {
        let estimate = Estimate {
            header: Header {
                t_ns: 5_000_000_000,
                seq: 2,
            },
            position_m: [3.0, -4.0],
            covariance_m2: [1.0, 0.0, 1.0],
            ranges_accepted: 2,
            ranges_rejected: 0,
        };
        let samples = vec![
            Sample {
                key: "navstack/m/auv/a1/estimate".into(),
                payload: encode(&estimate),
                attachment: Some(encode(&Origin {
                    sender: "localizer-a1".into(),
                    incarnation: 1,
                    seq: 2,
                })),
            },
            Sample {
                key: "navstack/m/auv/a1/estimate".into(),
                payload: vec![4, 0xff],
                attachment: None,
            },
        ];
        // The writer's summary counts what went in; the file gives it back.
        let mut file = std::io::Cursor::new(Vec::new());
        let mut w = Writer::new(&mut file).unwrap();
        for s in &samples {
            w.write(s).unwrap();
        }
        let summary = w.finish().unwrap();
        assert_eq!(
            (summary.samples, summary.undecodable, summary.keys),
            (2, 1, 1)
        );
        let bytes = file.into_inner();
        let raw = raw_samples(&bytes).unwrap();
        assert_eq!(
            raw.iter().map(|(_, s)| s.clone()).collect::<Vec<_>>(),
            samples
        );
        // The bad one has no header: it takes the last time seen.
        assert_eq!(raw[0].0, 5_000_000_000);
        assert_eq!(raw[1].0, 5_000_000_000);
        let json: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(Result::unwrap)
            .filter(|m| m.channel.message_encoding == "json")
            .collect();
        // The estimate's JSON, and the scene update it draws.
        let topics: Vec<&str> = json.iter().map(|m| m.channel.topic.as_str()).collect();
        assert_eq!(
            topics,
            vec!["navstack/m/auv/a1/estimate", crate::scene::TOPIC],
            "the undecodable one is on its raw channel only"
        );
        let channel = &json[0].channel;
        assert_eq!(channel.topic, "navstack/m/auv/a1/estimate");
        let schema = channel.schema.as_ref().expect("a schema");
        assert_eq!(
            (schema.name.as_str(), schema.encoding.as_str()),
            ("Estimate", "jsonschema")
        );
        let value: serde_json::Value = serde_json::from_slice(&json[0].data).unwrap();
        assert_eq!(value["position_m"], serde_json::json!([3.0, -4.0]));
    }
}
