//! Range checks for numeric values given on a command line, shared by every tracc binary
//! (`trainer`, `runtime`) and by the policy files' metadata, so a value means the same range
//! everywhere.
//!
//! Each parser has the `fn(&str) -> Result<T, String>` shape that clap's `value_parser` takes;
//! clap's message then names the flag and the value: `invalid value 'nan' for '--tau <TAU>':
//! `nan` is out of range: a time in s, finite, ≥ 0 and ≤ 1000000`. `"nan"`, `"inf"` and `"-inf"`
//! parse as `f64`, which is why a plain `f64` flag accepts them; every parser here refuses
//! non-finite values. (Give negative values as `--flag=-1`, or mark the flag
//! `allow_negative_numbers`, so clap does not read them as flags.)

/// The longest time any flag takes, s (about 11.6 days; `Duration` and tick counts stay far
/// from overflow).
pub const MAX_S: f64 = 1e6;

/// A finite number for which `ok` holds, described as `range` in the message otherwise.
pub fn float(s: &str, ok: impl Fn(f64) -> bool, range: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(x) if x.is_finite() && ok(x) => Ok(x),
        Ok(x) => Err(format!("{x} is out of range: {range}")),
        Err(_) => Err(format!("`{s}` is not a number: {range}")),
    }
}

/// An integer in `lo..=hi`, described as `what` in the message otherwise.
pub fn int(s: &str, lo: i128, hi: i128, what: &str) -> Result<i128, String> {
    match s.trim().parse::<i128>() {
        Ok(x) if (lo..=hi).contains(&x) => Ok(x),
        Ok(x) => Err(format!(
            "{x} is out of range: {what}, an integer {lo} to {hi}"
        )),
        Err(_) => Err(format!(
            "`{s}` is not an integer: {what}, an integer {lo} to {hi}"
        )),
    }
}

/// A finite number > 0 (rates, scales, budgets).
pub fn positive_f64(s: &str) -> Result<f64, String> {
    float(s, |x| x > 0.0, "a finite number > 0")
}

/// A finite number in `[0, 1]` (shares, probabilities).
pub fn unit_f64(s: &str) -> Result<f64, String> {
    float(s, |x| (0.0..=1.0).contains(&x), "a finite number in [0, 1]")
}

/// A time in s: finite, > 0, ≤ [`MAX_S`] (durations).
pub fn positive_s(s: &str) -> Result<f64, String> {
    float(
        s,
        |x| x > 0.0 && x <= MAX_S,
        &format!("a time in s, finite, > 0 and ≤ {MAX_S}"),
    )
}

/// A time in s: finite, ≥ 0, ≤ [`MAX_S`] (times from the start, e.g. a release time τ).
pub fn non_negative_s(s: &str) -> Result<f64, String> {
    float(
        s,
        |x| (0.0..=MAX_S).contains(&x),
        &format!("a time in s, finite, ≥ 0 and ≤ {MAX_S}"),
    )
}

/// A time window `MIN,MAX` in s with `0 ≤ MIN ≤ MAX ≤ MAX_S`, both finite (a PoNR window).
pub fn window_s(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("`{s}` is not MIN,MAX in s"))?;
    let (a, b) = (
        non_negative_s(a).map_err(|e| format!("MIN: {e}"))?,
        non_negative_s(b).map_err(|e| format!("MAX: {e}"))?,
    );
    if a <= b {
        Ok((a, b))
    } else {
        Err(format!("MIN {a} exceeds MAX {b}"))
    }
}

/// An angle in rad: finite, 0 to 0.5 (a joint-noise half-width).
pub fn noise_rad(s: &str) -> Result<f64, String> {
    float(
        s,
        |x| (0.0..=0.5).contains(&x),
        "a half-width in rad, finite, 0 to 0.5",
    )
}

/// Minutes: finite, > 0, ≤ 1440 (a day).
pub fn minutes(s: &str) -> Result<f64, String> {
    float(
        s,
        |x| x > 0.0 && x <= 1440.0,
        "minutes, finite, > 0 and ≤ 1440",
    )
}

/// A frame side in pixels: even (H.264's 4:2:0 needs it) and within 16..=4096.
pub fn even_pixels(s: &str) -> Result<u32, String> {
    let v = int(
        s,
        16,
        4096,
        "a frame side in pixels, even, within 16..=4096",
    )?;
    if v % 2 == 1 {
        return Err(format!(
            "{v} is odd: a frame side in pixels, even, within 16..=4096"
        ));
    }
    Ok(v as u32)
}

/// A count ≥ 1 (iterations, episodes, worlds, threads, repeats), at most 2^32.
pub fn positive_usize(s: &str) -> Result<usize, String> {
    int(s, 1, 1 << 32, "a count").map(|x| x as usize)
}

/// A count ≥ 1 as `u64` (seconds of a timeout), at most 2^32.
pub fn positive_u64(s: &str) -> Result<u64, String> {
    int(s, 1, 1 << 32, "a count").map(|x| x as u64)
}

/// A count: 0 to 2^32 (0: never).
pub fn count(s: &str) -> Result<u64, String> {
    int(s, 0, 1 << 32, "a count").map(|x| x as u64)
}

/// A timeout in ms: 1 to 60000.
pub fn timeout_ms(s: &str) -> Result<u64, String> {
    int(s, 1, 60_000, "a timeout in ms").map(|x| x as u64)
}

/// An evaluation episode index: 0 to 1000000.
pub fn episode(s: &str) -> Result<usize, String> {
    int(s, 0, 1_000_000, "an episode index").map(|x| x as usize)
}

/// Control periods (of a watchdog): 1 to 300 (10 s).
pub fn periods(s: &str) -> Result<u32, String> {
    int(s, 1, 300, "control periods").map(|x| x as u32)
}

/// `mode_machine`: 0 to 255.
pub fn mode_machine(s: &str) -> Result<u8, String> {
    int(s, 0, 255, "a robot type").map(|x| x as u8)
}

/// A seed: 0 to 2^64 − 1.
pub fn seed(s: &str) -> Result<u64, String> {
    int(s, 0, i128::from(u64::MAX), "a seed").map(|x| x as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_and_out_of_range_values_are_refused() {
        for bad in ["nan", "NaN", "inf", "-inf", "infinity", "", "x", "1e400"] {
            assert!(positive_f64(bad).is_err(), "{bad}");
            assert!(positive_s(bad).is_err(), "{bad}");
            assert!(non_negative_s(bad).is_err(), "{bad}");
            assert!(unit_f64(bad).is_err(), "{bad}");
        }
        assert_eq!(
            positive_f64("0"),
            Err("0 is out of range: a finite number > 0".into())
        );
        assert!(positive_f64("-1").is_err());
        assert_eq!(positive_f64("2.5"), Ok(2.5));
        assert_eq!(non_negative_s("0"), Ok(0.0));
        assert!(non_negative_s("-0.1").is_err());
        assert!(positive_s("2e6").is_err());
        assert_eq!(unit_f64("1"), Ok(1.0));
        assert!(unit_f64("1.01").is_err());
        for bad in ["0", "-1", "1.5", "nan", ""] {
            assert!(positive_usize(bad).is_err(), "{bad}");
            assert!(positive_u64(bad).is_err(), "{bad}");
        }
        assert_eq!(positive_usize("3"), Ok(3));
        assert_eq!(even_pixels("640"), Ok(640));
        assert_eq!(even_pixels("16"), Ok(16));
        for bad in ["641", "14", "4098", "-2", "nan", "64.0", ""] {
            assert!(even_pixels(bad).is_err(), "{bad}");
        }
        assert_eq!(positive_u64("300"), Ok(300));
        assert_eq!(window_s("0.5, 1.5"), Ok((0.5, 1.5)));
        for bad in ["1.5,0.5", "nan,1", "0,inf", "1", "-1,2", ""] {
            assert!(window_s(bad).is_err(), "{bad}");
        }
        assert!(mode_machine("256").is_err());
        assert_eq!(seed("18446744073709551615"), Ok(u64::MAX));
    }
}
