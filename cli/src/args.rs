//! Parsing of the numbers the command line takes (poses, goals, intrinsics, loss weights):
//! every malformed value is an error that says what was expected.

pub fn parse_floats<const N: usize>(s: &str, what: &str) -> Result<[f32; N], String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|x| {
            x.trim()
                .parse::<f32>()
                .map_err(|_| format!("`{x}` is not a number"))
        })
        .collect::<Result<_, _>>()?;
    let arr: [f32; N] = v.try_into().map_err(|v: Vec<f32>| {
        format!("{what} needs {N} comma-separated numbers, got {}", v.len())
    })?;
    if arr.iter().any(|x| !x.is_finite()) {
        return Err(format!("{what} must be finite"));
    }
    Ok(arr)
}

pub fn parse_state(s: &str) -> Result<[f32; 6], String> {
    parse_floats::<6>(s, "the state x,y,z,roll,pitch,yaw")
}

pub fn parse_pair(s: &str) -> Result<[f32; 2], String> {
    parse_floats::<2>(s, "the goal x,y")
}

pub fn parse_intrinsics(s: &str) -> Result<[f32; 4], String> {
    let k = parse_floats::<4>(s, "the intrinsics fx,fy,cx,cy")?;
    if k[0] <= 0.0 || k[1] <= 0.0 {
        return Err("the focal lengths fx, fy must be positive".into());
    }
    Ok(k)
}

pub fn parse_triple(s: &str) -> Result<[f32; 3], String> {
    let v = parse_floats::<3>(s, "the loss weights")?;
    if v.iter().any(|x| *x < 0.0) {
        return Err("loss weights must be non-negative".into());
    }
    Ok(v)
}

/// `name:weight,...` (e.g. `uav:2,ugv:1`): sampling weights per embodiment, non-negative.
pub fn parse_embodiment_weights(
    s: &str,
) -> Result<std::collections::BTreeMap<String, f64>, String> {
    let mut out = std::collections::BTreeMap::new();
    for part in s.split(',') {
        let (name, w) = part
            .split_once(':')
            .ok_or_else(|| format!("`{part}`: expected NAME:WEIGHT, e.g. uav:2"))?;
        let w: f64 = w
            .trim()
            .parse()
            .map_err(|_| format!("`{part}`: the weight is not a number"))?;
        if !(w.is_finite() && w >= 0.0) {
            return Err(format!(
                "`{part}`: the weight must be finite and non-negative"
            ));
        }
        out.insert(name.trim().to_string(), w);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::parse_embodiment_weights;

    #[test]
    fn embodiment_weights_parse_and_refuse_malformed_input() {
        let w = parse_embodiment_weights("uav:3, ugv:2").unwrap();
        assert_eq!((w["uav"], w["ugv"]), (3.0, 2.0));
        for bad in ["uav", "uav:x", "uav:-1", "uav:inf", "uav:1,ugv"] {
            assert!(
                parse_embodiment_weights(bad).is_err(),
                "`{bad}` was accepted"
            );
        }
    }
}
