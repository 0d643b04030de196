//! A report directory: written after a run, read back by `doggy-rt report`; the HDR
//! interval log of every histogram.

use super::*;

/// A report directory read back: the report, its histograms and series.
pub struct Saved {
    /// `report.json`.
    pub report: Report,
    /// `latency.hlog`.
    pub histograms: Histograms,
    /// `wakeup_series.json`.
    pub series: Series,
    /// `robot_series.json` (empty for a run without ground truth, or an older report).
    pub robot_series: doggy_monitor::track::RobotSeries,
}

impl Saved {
    /// Everything of a finished run.
    pub fn from_run(meta: &RunMeta, run: &RunOutcome) -> Self {
        Self {
            report: Report::new(meta, run),
            histograms: histograms(run),
            series: series(run),
            robot_series: run.robot_series.clone(),
        }
    }

    /// Read a report directory.
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join(REPORT_JSON);
        let text = std::fs::read_to_string(&path).with_context(|| {
            format!(
                "cannot read {} (is {} a report directory?)",
                path.display(),
                dir.display()
            )
        })?;
        let report: Report = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a doggy-rt report", path.display()))?;
        let histograms = read_hdr_log(&dir.join(HDR_LOG))?;
        let series_path = dir.join(WAKEUP_SERIES);
        let series = match std::fs::read_to_string(&series_path) {
            Ok(t) => serde_json::from_str(&t)
                .with_context(|| format!("{} is malformed", series_path.display()))?,
            Err(_) => Series::new(),
        };
        let robot_path = dir.join(ROBOT_SERIES);
        let robot_series = match std::fs::read_to_string(&robot_path) {
            Ok(t) => serde_json::from_str(&t)
                .with_context(|| format!("{} is malformed", robot_path.display()))?,
            Err(_) => doggy_monitor::track::RobotSeries::default(),
        };
        Ok(Self {
            report,
            histograms,
            series,
            robot_series,
        })
    }
}

/// Write histograms as an HdrHistogram interval log, one tagged interval each
/// (readable by HdrHistogram's `HistogramLogProcessor` and by [`read_hdr_log`]).
pub fn write_hdr_log(path: &Path, hists: &Histograms) -> Result<()> {
    use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
    use hdrhistogram::serialization::V2DeflateSerializer;
    let mut out = Vec::new();
    let mut serializer = V2DeflateSerializer::new();
    {
        let mut w = IntervalLogWriterBuilder::new()
            .add_comment("doggy-rt latency histograms, values in ns")
            .with_max_value_divisor(1000.0)
            .begin_log_with(&mut out, &mut serializer)
            .map_err(|e| anyhow::anyhow!("hdr log: {e:?}"))?;
        for (tag, h) in hists {
            let tag = Tag::new(tag).with_context(|| format!("bad histogram tag `{tag}`"))?;
            w.write_histogram(
                h,
                std::time::Duration::ZERO,
                std::time::Duration::ZERO,
                Some(tag),
            )
            .map_err(|e| anyhow::anyhow!("hdr log: {e:?}"))?;
        }
    }
    std::fs::write(path, out).with_context(|| format!("cannot write {}", path.display()))
}

/// Read back what [`write_hdr_log`] wrote (a missing file gives no histograms).
pub fn read_hdr_log(path: &Path) -> Result<Histograms> {
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
    use hdrhistogram::serialization::Deserializer;
    let Ok(bytes) = std::fs::read(path) else {
        return Ok(Histograms::new());
    };
    let mut out = Histograms::new();
    let mut d = Deserializer::new();
    for entry in IntervalLogIterator::new(&bytes) {
        let entry = entry.map_err(|e| anyhow::anyhow!("{}: {e:?}", path.display()))?;
        if let LogEntry::Interval(h) = entry {
            let raw = base64_decode(h.encoded_histogram())
                .with_context(|| format!("{}: bad base64", path.display()))?;
            let hist: Histogram<u64> = d
                .deserialize(&mut raw.as_slice())
                .map_err(|e| anyhow::anyhow!("{}: {e:?}", path.display()))?;
            let tag = h.tag().map_or(String::new(), |t| t.as_str().to_string());
            out.push((tag, hist));
        }
    }
    Ok(out)
}

fn base64_decode(s: &str) -> Option<Vec<u8>> {
    fn val(c: u8) -> Option<u32> {
        Some(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return None,
        } as u32)
    }
    let bytes: Vec<u8> = s
        .bytes()
        .filter(|c| *c != b'=' && !c.is_ascii_whitespace())
        .collect();
    let mut out = Vec::with_capacity(bytes.len() * 3 / 4);
    for chunk in bytes.chunks(4) {
        let mut acc = 0u32;
        for (i, c) in chunk.iter().enumerate() {
            acc |= val(*c)? << (18 - 6 * i);
        }
        let n = chunk.len() * 6 / 8;
        for i in 0..n {
            out.push((acc >> (16 - 8 * i)) as u8);
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hdr_log_round_trips_every_histogram() {
        let mut a = doggy_bus::latency::histogram();
        for v in [1_000u64, 2_000, 3_000_000, 9_999_999_999] {
            a.record(v).unwrap();
        }
        let b = doggy_bus::latency::histogram();
        let hists = vec![
            ("task.pd.wakeup_latency".to_string(), a.clone()),
            ("e2e.total".to_string(), b),
        ];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(HDR_LOG);
        write_hdr_log(&path, &hists).unwrap();
        let back = read_hdr_log(&path).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[0].0, "task.pd.wakeup_latency");
        assert_eq!(back[0].1, a);
        assert_eq!(back[1].1.len(), 0);
    }

    #[test]
    fn base64_decodes_padded_input() {
        assert_eq!(base64_decode("aGVsbG8=").unwrap(), b"hello");
        assert_eq!(base64_decode("aGk=").unwrap(), b"hi");
        assert!(base64_decode("a$==").is_none());
    }
}
