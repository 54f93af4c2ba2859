//! EEGLAB datasets: a `.set` MAT v5 file holding the `EEG` struct, with the samples either
//! inline (`EEG.data` numeric) or in a `.fdt` file next to it (`EEG.data` is its file name;
//! little-endian float32, column-major channels x samples, i.e. all channels of sample 0,
//! then all channels of sample 1, ...). Both the classic layout (one variable `EEG`) and the
//! flat one newer EEGLAB writes (each field a variable) are read.

use crate::mat::{self, MatValue};
use crate::{Channel, ChannelKind, EegError, Event, Recording};
use std::io::Write;
use std::path::{Path, PathBuf};

const FORMAT: &str = "EEGLAB .set";
/// More channels than any EEG system has; a larger count means a corrupt header.
const MAX_CHANNELS: usize = 100_000;

/// The fields of an EEGLAB dataset, wherever the file put them.
struct SetFields<'a> {
    vars: &'a [(String, MatValue)],
    eeg: Option<&'a MatValue>,
}

impl<'a> SetFields<'a> {
    fn new(vars: &'a [(String, MatValue)]) -> Self {
        let eeg = vars.iter().find(|(n, v)| n == "EEG" && matches!(v, MatValue::Struct { .. })).map(|(_, v)| v);
        SetFields { vars, eeg }
    }
    fn get(&self, name: &str) -> Option<&'a MatValue> {
        match self.eeg {
            Some(s) => s.field(0, name),
            None => self.vars.iter().find(|(n, _)| n == name).map(|(_, v)| v),
        }
    }
    fn number(&self, name: &str, path: &Path) -> Result<f64, EegError> {
        self.get(name)
            .and_then(MatValue::as_f64)
            .ok_or_else(|| EegError::format(path, FORMAT, format!("EEG.{name} is missing or not a number")))
    }
}

/// Reads an EEGLAB `.set` (and its `.fdt`, if the data lives there).
pub fn read_set(path: &Path) -> Result<Recording, EegError> {
    let vars = mat::read_mat_file(path)?;
    let f = SetFields::new(&vars);
    if f.eeg.is_none() && f.get("srate").is_none() {
        return Err(EegError::format(path, FORMAT, "no EEG struct and no top-level EEG fields (srate, data, ...)"));
    }
    let sfreq = f.number("srate", path)?;
    let nbchan = count_field(&f, "nbchan", path)?;
    let pnts = count_field(&f, "pnts", path)?;
    let trials = f.get("trials").and_then(MatValue::as_f64).unwrap_or(1.0);
    if !(sfreq.is_finite() && sfreq > 0.0) {
        return Err(EegError::format(path, FORMAT, format!("EEG.srate = {sfreq} is not a positive rate")));
    }
    if trials != 1.0 {
        return Err(EegError::unsupported(
            path,
            FORMAT,
            format!("epoched dataset (EEG.trials = {trials}); this reader expects continuous data (trials = 1)"),
        ));
    }
    if nbchan > MAX_CHANNELS {
        return Err(EegError::format(
            path,
            FORMAT,
            format!("EEG.nbchan = {nbchan} is implausible (more than {MAX_CHANNELS})"),
        ));
    }
    // Data first: its size check against the file bounds nbchan x pnts before we allocate.
    let data = read_data(&f, nbchan, pnts, path)?;
    let channels = read_chanlocs(&f, nbchan, path)?;
    let events = read_events(&f, pnts, path)?;
    Ok(Recording { channels, sfreq, data, events })
}

fn count_field(f: &SetFields, name: &str, path: &Path) -> Result<usize, EegError> {
    let x = f.number(name, path)?;
    if !(x.is_finite() && x >= 0.0 && x.fract() == 0.0 && x < 1e12) {
        return Err(EegError::format(path, FORMAT, format!("EEG.{name} = {x} is not a count")));
    }
    Ok(x as usize)
}

fn read_chanlocs(f: &SetFields, nbchan: usize, path: &Path) -> Result<Vec<Channel>, EegError> {
    let locs = f.get("chanlocs");
    let n_locs = match locs {
        Some(v @ MatValue::Struct { .. }) => v.len(),
        _ => 0,
    };
    if n_locs != 0 && n_locs != nbchan {
        return Err(EegError::format(
            path,
            FORMAT,
            format!("EEG.chanlocs has {n_locs} entries but EEG.nbchan = {nbchan}"),
        ));
    }
    let mut channels = Vec::with_capacity(nbchan);
    for i in 0..nbchan {
        let label = locs.and_then(|l| l.field(i, "labels")).and_then(MatValue::as_string);
        let name = label.filter(|s| !s.trim().is_empty()).unwrap_or_else(|| format!("E{}", i + 1));
        let ty = locs.and_then(|l| l.field(i, "type")).and_then(MatValue::as_string).unwrap_or_default();
        let kind = if ty.trim().is_empty() { ChannelKind::from_name(&name) } else { ChannelKind::from_type_str(&ty) };
        channels.push(Channel { name: name.trim().to_string(), kind, unit: "uV".into() });
    }
    Ok(channels)
}

fn read_data(f: &SetFields, nbchan: usize, pnts: usize, path: &Path) -> Result<Vec<Vec<f32>>, EegError> {
    let total = nbchan.checked_mul(pnts).ok_or_else(|| EegError::format(path, FORMAT, "nbchan x pnts overflows"))?;
    match f.get("data") {
        Some(MatValue::Numeric { data, .. }) => {
            if data.len() != total {
                return Err(EegError::format(
                    path,
                    FORMAT,
                    format!(
                        "inline EEG.data holds {} values but nbchan x pnts = {nbchan} x {pnts} = {total}",
                        data.len()
                    ),
                ));
            }
            Ok(demultiplex(nbchan, pnts, |i| data[i] as f32))
        }
        Some(v @ MatValue::Char { .. }) => {
            let name = v.as_string().unwrap_or_default();
            let fdt = path.parent().unwrap_or(Path::new(".")).join(name.trim());
            read_fdt(&fdt, nbchan, pnts)
        }
        _ => Err(EegError::format(path, FORMAT, "EEG.data is missing (neither an array nor a .fdt file name)")),
    }
}

/// Reads a `.fdt` file (float32 LE, column-major nbchan x pnts): in blocks of samples that
/// stay in cache, each transposed into the channel rows, so the file is never held whole.
pub fn read_fdt(fdt: &Path, nbchan: usize, pnts: usize) -> Result<Vec<Vec<f32>>, EegError> {
    use std::io::Read;
    let mut file = std::fs::File::open(fdt).map_err(|e| EegError::io(fdt, e))?;
    let len = file.metadata().map_err(|e| EegError::io(fdt, e))?.len();
    let expected = nbchan.saturating_mul(pnts).saturating_mul(4);
    if len != expected as u64 {
        return Err(EegError::format(
            fdt,
            "EEGLAB .fdt",
            format!("{len} bytes, but the .set says {nbchan} channels x {pnts} samples x 4 bytes = {expected}"),
        ));
    }
    let mut rows: Vec<Vec<f32>> = (0..nbchan).map(|_| Vec::with_capacity(pnts)).collect();
    if nbchan == 0 {
        return Ok(rows);
    }
    // About 64 KiB of file per block.
    let block = (16384 / nbchan).max(1);
    let mut buf = vec![0u8; block * nbchan * 4];
    let mut done = 0;
    while done < pnts {
        let n = block.min(pnts - done);
        let bytes = &mut buf[..n * nbchan * 4];
        file.read_exact(bytes).map_err(|e| EegError::io(fdt, e))?;
        for (c, row) in rows.iter_mut().enumerate() {
            row.extend(bytes.chunks_exact(4 * nbchan).map(|s| {
                let v = &s[4 * c..4 * c + 4];
                f32::from_le_bytes([v[0], v[1], v[2], v[3]])
            }));
        }
        done += n;
    }
    Ok(rows)
}

/// Column-major (multiplexed) to channel rows; `get(i)` must be valid for `i < nbchan * pnts`.
fn demultiplex(nbchan: usize, pnts: usize, get: impl Fn(usize) -> f32) -> Vec<Vec<f32>> {
    let mut rows = vec![Vec::with_capacity(pnts); nbchan];
    for t in 0..pnts {
        for (c, row) in rows.iter_mut().enumerate() {
            row.push(get(t * nbchan + c));
        }
    }
    rows
}

fn read_events(f: &SetFields, pnts: usize, path: &Path) -> Result<Vec<Event>, EegError> {
    let ev = match f.get("event") {
        Some(v @ MatValue::Struct { .. }) => v,
        _ => return Ok(Vec::new()),
    };
    let mut events = Vec::with_capacity(ev.len());
    for i in 0..ev.len() {
        let label = match ev.field(i, "type") {
            Some(v @ MatValue::Char { .. }) => v.as_string().unwrap_or_default(),
            Some(MatValue::Numeric { data, .. }) => data.first().map(|x| format_number(*x)).unwrap_or_default(),
            _ => String::new(),
        };
        let latency = ev
            .field(i, "latency")
            .and_then(MatValue::as_f64)
            .ok_or_else(|| EegError::format(path, FORMAT, format!("EEG.event({}) has no numeric latency", i + 1)))?;
        // EEGLAB latencies are 1-based and may be fractional; MNE places the event at
        // round((latency - 1) / srate * srate) with numpy's round-half-to-even.
        let s = (latency - 1.0).round_ties_even();
        if s.is_finite() && s >= 0.0 && (s as usize) < pnts.max(1) {
            events.push(Event { sample: s as usize, label });
        }
    }
    crate::sort_events(&mut events);
    Ok(events)
}

fn format_number(x: f64) -> String {
    if x.fract() == 0.0 && x.abs() < 1e15 { format!("{}", x as i64) } else { format!("{x}") }
}

// ---------------------------------------------------------------------------------------------
// Writing

/// Writes `rec` as an EEGLAB dataset: `set_path` (the `EEG` struct, MAT v5) and a `.fdt` of the
/// same stem beside it. `positions` are optional EEGLAB Cartesian electrode positions
/// (X towards the nose, Y towards the left ear, Z up), one per channel. Returns both paths.
pub fn write_set(rec: &Recording, set_path: &Path, positions: Option<&[[f64; 3]]>) -> Result<Vec<PathBuf>, EegError> {
    let fdt_path = set_path.with_extension("fdt");
    let fdt_name = fdt_path.file_name().and_then(|n| n.to_str()).unwrap_or("data.fdt").to_string();
    let set_name = set_path.file_name().and_then(|n| n.to_str()).unwrap_or("data.set").to_string();
    write_fdt(rec, &fdt_path)?;
    let eeg = eeg_struct(rec, &set_name, &fdt_name, positions);
    mat::write_mat_file(set_path, &[("EEG", eeg)], false)?;
    Ok(vec![set_path.to_path_buf(), fdt_path])
}

fn write_fdt(rec: &Recording, fdt_path: &Path) -> Result<(), EegError> {
    let n = rec.n_samples();
    let mut bytes = Vec::with_capacity(n * rec.data.len() * 4);
    for t in 0..n {
        for row in &rec.data {
            bytes.extend_from_slice(&row.get(t).copied().unwrap_or(0.0).to_le_bytes());
        }
    }
    let mut file = std::fs::File::create(fdt_path).map_err(|e| EegError::io(fdt_path, e))?;
    file.write_all(&bytes).map_err(|e| EegError::io(fdt_path, e))
}

fn eeg_struct(rec: &Recording, set_name: &str, fdt_name: &str, positions: Option<&[[f64; 3]]>) -> MatValue {
    let n = rec.n_samples();
    let nbchan = rec.channels.len();
    let chanlocs = chanlocs_struct(rec, positions);
    let s = MatValue::string;
    let num = MatValue::scalar;
    let e = MatValue::empty;
    MatValue::struct1(vec![
        ("setname", s(set_name.trim_end_matches(".set"))),
        ("filename", s(set_name)),
        ("filepath", s("")),
        ("subject", s("")),
        ("group", s("")),
        ("condition", s("")),
        ("session", e()),
        ("comments", s("written by make-paper eeg")),
        ("nbchan", num(nbchan as f64)),
        ("trials", num(1.0)),
        ("pnts", num(n as f64)),
        ("srate", num(rec.sfreq)),
        ("xmin", num(0.0)),
        ("xmax", num(n.saturating_sub(1) as f64 / rec.sfreq)),
        ("times", e()),
        ("data", s(fdt_name)),
        ("icaact", e()),
        ("icawinv", e()),
        ("icasphere", e()),
        ("icaweights", e()),
        ("icachansind", e()),
        ("chanlocs", chanlocs.clone()),
        ("urchanlocs", e()),
        ("chaninfo", chaninfo()),
        ("ref", s("common")),
        ("event", events_struct(rec, false)),
        ("urevent", events_struct(rec, true)),
        ("eventdescription", MatValue::Cell { dims: vec![0, 0], items: vec![] }),
        ("epoch", e()),
        ("epochdescription", MatValue::Cell { dims: vec![0, 0], items: vec![] }),
        ("reject", e()),
        ("stats", e()),
        ("specdata", e()),
        ("specicaact", e()),
        ("splinefile", s("")),
        ("icasplinefile", s("")),
        ("dipfit", e()),
        ("history", s("")),
        ("saved", s("justloaded")),
        ("etc", e()),
        ("datfile", s(fdt_name)),
    ])
}

fn chaninfo() -> MatValue {
    MatValue::struct1(vec![
        ("plotrad", MatValue::empty()),
        ("shrink", MatValue::empty()),
        ("nosedir", MatValue::string("+X")),
        ("nodatchans", MatValue::empty()),
        ("icachansind", MatValue::empty()),
    ])
}

fn chanlocs_struct(rec: &Recording, positions: Option<&[[f64; 3]]>) -> MatValue {
    let fields: Vec<String> =
        ["labels", "type", "theta", "radius", "X", "Y", "Z", "sph_theta", "sph_phi", "sph_radius", "urchan", "ref"]
            .iter()
            .map(|s| s.to_string())
            .collect();
    let elems = rec
        .channels
        .iter()
        .enumerate()
        .map(|(i, ch)| {
            let pos = positions.and_then(|p| p.get(i));
            let mut v = vec![MatValue::string(&ch.name), MatValue::string(&ch.kind.as_str().to_ascii_uppercase())];
            v.extend(position_values(pos));
            v.push(MatValue::scalar((i + 1) as f64));
            v.push(MatValue::string(""));
            v
        })
        .collect();
    MatValue::Struct { dims: vec![1, rec.channels.len()], fields, elems }
}

/// theta, radius, X, Y, Z, sph_theta, sph_phi, sph_radius as EEGLAB derives them from X, Y, Z.
fn position_values(pos: Option<&[f64; 3]>) -> Vec<MatValue> {
    let Some(&[x, y, z]) = pos else {
        return (0..8).map(|_| MatValue::empty()).collect();
    };
    let sph_theta = y.atan2(x).to_degrees();
    let sph_phi = z.atan2(x.hypot(y)).to_degrees();
    let sph_radius = (x * x + y * y + z * z).sqrt();
    [-sph_theta, 0.5 - sph_phi / 180.0, x, y, z, sph_theta, sph_phi, sph_radius]
        .into_iter()
        .map(MatValue::scalar)
        .collect()
}

fn events_struct(rec: &Recording, ur: bool) -> MatValue {
    let mut fields = vec!["type".to_string(), "latency".to_string(), "duration".to_string()];
    if !ur {
        fields.push("urevent".to_string());
    }
    let elems = rec
        .events
        .iter()
        .enumerate()
        .map(|(i, ev)| {
            let mut v =
                vec![MatValue::string(&ev.label), MatValue::scalar(ev.sample as f64 + 1.0), MatValue::scalar(1.0)];
            if !ur {
                v.push(MatValue::scalar((i + 1) as f64));
            }
            v
        })
        .collect();
    MatValue::Struct { dims: vec![1, rec.events.len()], fields, elems }
}
