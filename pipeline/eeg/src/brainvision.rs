//! BrainVision Core Data Format: a text header (`.vhdr`, versions 1.0 and 2.0), a marker
//! file (`.vmrk`) and a binary data file (`.eeg`). Binary formats INT_16, INT_32 and
//! IEEE_FLOAT_32, MULTIPLEXED or VECTORIZED orientation, per-channel resolution and unit
//! (`Chn=<name>,<ref>,<resolution>,<unit>`; `\1` in a name stands for a comma).
//! Values are converted to microvolts; marker positions are 1-based in the file.

use crate::{Channel, ChannelKind, EegError, Event, Recording, decode_text, to_microvolts};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

const FORMAT: &str = "BrainVision";

/// An INI-like file: section -> key -> value (keys as written).
type Ini = HashMap<String, HashMap<String, String>>;

fn parse_ini(text: &str) -> Ini {
    let mut ini: Ini = HashMap::new();
    let mut section = String::new();
    for line in text.lines() {
        let line = line.trim();
        if line.is_empty() || line.starts_with(';') {
            continue;
        }
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            section = name.trim().to_string();
        } else if let Some((k, v)) = line.split_once('=') {
            ini.entry(section.clone()).or_default().insert(k.trim().to_string(), v.trim().to_string());
        }
    }
    ini
}

fn read_text(path: &Path) -> Result<String, EegError> {
    let bytes = std::fs::read(path).map_err(|e| EegError::io(path, e))?;
    Ok(decode_text(&bytes))
}

/// Sample encodings of the binary data file.
#[derive(Debug, Clone, Copy)]
enum Binary {
    Int16,
    Int32,
    Float32,
}

impl Binary {
    fn width(self) -> usize {
        match self {
            Binary::Int16 => 2,
            _ => 4,
        }
    }
    fn decode(self, b: &[u8]) -> f64 {
        match (self, b) {
            (Binary::Int16, [a, c, ..]) => i16::from_le_bytes([*a, *c]) as f64,
            (Binary::Int32, [a, c, d, e, ..]) => i32::from_le_bytes([*a, *c, *d, *e]) as f64,
            (Binary::Float32, [a, c, d, e, ..]) => f32::from_le_bytes([*a, *c, *d, *e]) as f64,
            _ => 0.0,
        }
    }
}

/// The parts of a header the reader needs.
struct Header {
    data_file: PathBuf,
    marker_file: Option<PathBuf>,
    binary: Binary,
    vectorized: bool,
    channels: Vec<Channel>,
    /// Multiplies a raw value into the channel's output unit (µV for voltages).
    scales: Vec<f64>,
    sfreq: f64,
}

/// Reads a BrainVision recording from its `.vhdr`.
pub fn read_vhdr(path: &Path) -> Result<Recording, EegError> {
    let header = parse_header(path)?;
    let data = read_binary(&header)?;
    let events = match &header.marker_file {
        Some(m) => read_vmrk(m)?,
        None => Vec::new(),
    };
    let n = data.first().map_or(0, Vec::len);
    let mut events: Vec<Event> = events.into_iter().filter(|e| e.sample < n.max(1)).collect();
    crate::sort_events(&mut events);
    Ok(Recording { channels: header.channels, sfreq: header.sfreq, data, events })
}

fn parse_header(path: &Path) -> Result<Header, EegError> {
    let text = read_text(path)?;
    let first = text.lines().next().unwrap_or("").trim_start_matches('\u{feff}').trim();
    if !(first.starts_with("Brain Vision Data Exchange Header File")
        || first.starts_with("BrainVision Data Exchange Header File"))
    {
        return Err(EegError::format(
            path,
            FORMAT,
            format!("first line {first:?} is not a BrainVision header identification"),
        ));
    }
    let ini = parse_ini(&text);
    let common = ini.get("Common Infos").ok_or_else(|| EegError::format(path, FORMAT, "no [Common Infos] section"))?;
    let get =
        |k: &str| common.get(k).ok_or_else(|| EegError::format(path, FORMAT, format!("[Common Infos] lacks {k}")));
    let dir = path.parent().unwrap_or(Path::new("."));
    let data_file = dir.join(get("DataFile")?);
    let marker_file = common.get("MarkerFile").map(|m| dir.join(m));
    let format = common.get("DataFormat").map_or("BINARY", String::as_str);
    if !format.eq_ignore_ascii_case("BINARY") {
        return Err(EegError::unsupported(path, FORMAT, format!("DataFormat={format}; only BINARY is read")));
    }
    let vectorized =
        match common.get("DataOrientation").map_or("MULTIPLEXED", String::as_str).to_ascii_uppercase().as_str() {
            "MULTIPLEXED" => false,
            "VECTORIZED" => true,
            other => return Err(EegError::unsupported(path, FORMAT, format!("DataOrientation={other}"))),
        };
    let n_ch: usize = get("NumberOfChannels")?
        .parse()
        .map_err(|_| EegError::format(path, FORMAT, "NumberOfChannels is not a count"))?;
    if n_ch > 100_000 {
        return Err(EegError::format(path, FORMAT, format!("NumberOfChannels={n_ch} is implausible")));
    }
    let interval: f64 = get("SamplingInterval")?
        .parse()
        .map_err(|_| EegError::format(path, FORMAT, "SamplingInterval is not a number"))?;
    if !(interval.is_finite() && interval > 0.0) {
        return Err(EegError::format(
            path,
            FORMAT,
            format!("SamplingInterval={interval} (microseconds) must be positive"),
        ));
    }
    let bin = ini.get("Binary Infos").and_then(|b| b.get("BinaryFormat")).map_or("INT_16", String::as_str);
    let binary = match bin.to_ascii_uppercase().as_str() {
        "INT_16" => Binary::Int16,
        "INT_32" => Binary::Int32,
        "IEEE_FLOAT_32" => Binary::Float32,
        other => {
            return Err(EegError::unsupported(
                path,
                FORMAT,
                format!("BinaryFormat={other} (expected INT_16, INT_32 or IEEE_FLOAT_32)"),
            ));
        }
    };
    let (channels, scales) = parse_channels(path, ini.get("Channel Infos"), n_ch)?;
    Ok(Header { data_file, marker_file, binary, vectorized, channels, scales, sfreq: 1e6 / interval })
}

fn parse_channels(
    path: &Path,
    infos: Option<&HashMap<String, String>>,
    n_ch: usize,
) -> Result<(Vec<Channel>, Vec<f64>), EegError> {
    let mut channels = Vec::with_capacity(n_ch);
    let mut scales = Vec::with_capacity(n_ch);
    for i in 1..=n_ch {
        let line = infos.and_then(|m| m.get(&format!("Ch{i}"))).ok_or_else(|| {
            EegError::format(path, FORMAT, format!("[Channel Infos] lacks Ch{i} (NumberOfChannels = {n_ch})"))
        })?;
        let parts: Vec<String> = line.split(',').map(|p| p.replace("\\1", ",")).collect();
        let name = parts.first().cloned().unwrap_or_default();
        let resolution = match parts.get(2).map(|s| s.trim()).filter(|s| !s.is_empty()) {
            Some(r) => r
                .parse::<f64>()
                .map_err(|_| EegError::format(path, FORMAT, format!("Ch{i}: resolution {r:?} is not a number")))?,
            None => 1.0,
        };
        let unit = parts.get(3).map(|s| s.trim().to_string()).unwrap_or_default();
        let (unit_out, factor) = match to_microvolts(&unit) {
            Some(f) => ("uV".to_string(), f),
            None => (unit.clone(), 1.0),
        };
        channels.push(Channel { kind: ChannelKind::from_name(&name), name, unit: unit_out });
        scales.push(resolution * factor);
    }
    Ok((channels, scales))
}

fn read_binary(h: &Header) -> Result<Vec<Vec<f32>>, EegError> {
    let path = &h.data_file;
    let bytes = std::fs::read(path).map_err(|e| EegError::io(path, e))?;
    let n_ch = h.channels.len();
    let frame = n_ch * h.binary.width();
    if frame == 0 {
        return Ok(Vec::new());
    }
    if bytes.len() % frame != 0 {
        return Err(EegError::format(
            path,
            FORMAT,
            format!(
                "{} bytes is not a whole number of samples of {n_ch} channels x {} bytes",
                bytes.len(),
                h.binary.width()
            ),
        ));
    }
    let n = bytes.len() / frame;
    let w = h.binary.width();
    let mut data = vec![Vec::with_capacity(n); n_ch];
    for (c, row) in data.iter_mut().enumerate() {
        let scale = h.scales[c];
        for t in 0..n {
            let idx = if h.vectorized { c * n + t } else { t * n_ch + c };
            let v = h.binary.decode(&bytes[idx * w..idx * w + w]);
            row.push((v * scale) as f32);
        }
    }
    Ok(data)
}

/// Reads markers: `Mk<n>=<type>,<description>,<position>,<size>,<channel>[,<date>]`.
/// The label is the description (`S  4`), or the type when the description is empty.
pub fn read_vmrk(path: &Path) -> Result<Vec<Event>, EegError> {
    let text = read_text(path)?;
    let ini = parse_ini(&text);
    let Some(markers) = ini.get("Marker Infos") else {
        return Ok(Vec::new());
    };
    let mut numbered: Vec<(u64, Event)> = Vec::new();
    for (k, v) in markers {
        let Some(num) = k.strip_prefix("Mk").and_then(|n| n.parse::<u64>().ok()) else { continue };
        let parts: Vec<&str> = v.split(',').collect();
        let pos = parts.get(2).and_then(|p| p.trim().parse::<u64>().ok()).ok_or_else(|| {
            EegError::format(
                path,
                "BrainVision marker file",
                format!("{k}: position {:?} is not a 1-based sample", parts.get(2)),
            )
        })?;
        let desc = parts.get(1).map(|s| s.replace("\\1", ",")).unwrap_or_default();
        let label = if desc.trim().is_empty() { parts.first().unwrap_or(&"").to_string() } else { desc };
        numbered.push((num, Event { sample: pos.saturating_sub(1) as usize, label }));
    }
    numbered.sort_by_key(|(n, _)| *n);
    Ok(numbered.into_iter().map(|(_, e)| e).collect())
}
