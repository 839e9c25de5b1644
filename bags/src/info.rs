//! `densepcr bag info`: what `ros2 bag info` prints, from a full scan (so it works on bags
//! without a summary too).

use std::fmt::Write as _;

use crate::read::Bag;

/// A UTC time as `ros2 bag info` prints it: `Nov 14 2023 22:13:20.000000000 (1700000000.000000000)`.
pub fn format_time(ns: u64) -> String {
    let secs = ns / 1_000_000_000;
    let frac = ns % 1_000_000_000;
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    const MONTHS: [&str; 12] =
        ["Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec"];
    let name = MONTHS[(month as usize).clamp(1, 12) - 1];
    format!(
        "{name} {day:2} {year} {:02}:{:02}:{:02}.{frac:09} ({secs}.{frac:09})",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

fn human_size(bytes: u64) -> String {
    let units = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut v = bytes as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < units.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 { format!("{bytes} B") } else { format!("{v:.1} {}", units[u]) }
}

/// The report, as text.
pub fn render(bag: &Bag) -> String {
    let mut o = String::new();
    let names: Vec<String> = bag.files.iter().map(|f| f.name.clone()).collect();
    let size: u64 = bag.files.iter().map(|f| f.len).sum();
    let _ = writeln!(o, "Files:             {}", names.join("\n                   "));
    let _ = writeln!(o, "Bag size:          {}", human_size(size));
    let _ = writeln!(o, "Storage id:        mcap");
    let profile: Vec<String> =
        bag.files.iter().map(|f| f.profile.clone().unwrap_or_else(|| "?".into())).collect();
    let _ = writeln!(o, "Profile:           {}", profile.join(", "));
    match bag.time_range() {
        Some((start, end)) => {
            let d = end - start;
            let _ =
                writeln!(o, "Duration:          {}.{:09}s", d / 1_000_000_000, d % 1_000_000_000);
            let _ = writeln!(o, "Start:             {}", format_time(start));
            let _ = writeln!(o, "End:               {}", format_time(end));
        }
        None => {
            let _ = writeln!(o, "Duration:          0s");
        }
    }
    let _ = writeln!(o, "Messages:          {}", bag.message_count());
    let mut compressions: Vec<String> = Vec::new();
    let mut chunks = 0;
    for f in &bag.files {
        for c in &f.chunks {
            chunks += 1;
            let name =
                if c.compression.is_empty() { "none".to_owned() } else { c.compression.clone() };
            if !compressions.contains(&name) {
                compressions.push(name);
            }
        }
    }
    let comp = if compressions.is_empty() {
        "none (unchunked)".to_owned()
    } else {
        format!("{} ({chunks} chunks)", compressions.join(", "))
    };
    let _ = writeln!(o, "Chunk compression: {comp}");
    let _ = write!(o, "Topic information: ");
    for (i, t) in bag.topics.iter().enumerate() {
        if i > 0 {
            let _ = write!(o, "                   ");
        }
        let freq = if t.count >= 2 && t.last_ns > t.first_ns {
            format!("{:.3} Hz", (t.count - 1) as f64 * 1e9 / (t.last_ns - t.first_ns) as f64)
        } else {
            "-".to_owned()
        };
        let _ = writeln!(
            o,
            "Topic: {} | Type: {} | Count: {} | Frequency: {} | Serialization Format: {}{}",
            t.name,
            if t.type_name.is_empty() { "?" } else { &t.type_name },
            t.count,
            freq,
            t.message_encoding,
            if t.kind.is_none() { " (not decoded by densepcr)" } else { "" }
        );
    }
    if bag.topics.is_empty() {
        let _ = writeln!(o);
    }
    for f in &bag.files {
        if let Some(stop) = &f.stop {
            let _ = writeln!(
                o,
                "Damaged:           {}: reading stopped at byte {}: {}",
                f.name, stop.offset, stop.reason
            );
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_format_in_utc() {
        assert_eq!(
            format_time(1_700_000_000_123_456_789),
            "Nov 14 2023 22:13:20.123456789 (1700000000.123456789)"
        );
        assert_eq!(format_time(0), "Jan  1 1970 00:00:00.000000000 (0.000000000)");
        assert_eq!(
            format_time(951_782_400_000_000_000),
            "Feb 29 2000 00:00:00.000000000 (951782400.000000000)"
        );
    }
}
