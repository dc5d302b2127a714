//! Root finding on a bracket: where inside a step a ray meets a sphere or a
//! disk's plane.

/// Root of g on [0, 1] given g(0) and g(1) of opposite signs (Illinois method,
/// bracketing, so it always converges). Located to ~1e-13 of the step.
/// Without a sign change: 0 where g(0) = 0, else 1.
pub fn find_root(g: impl Fn(f64) -> f64) -> f64 {
    let (mut a, mut b) = (0.0f64, 1.0f64);
    let (mut fa, mut fb) = (g(a), g(b));
    if fa == 0.0 {
        return a;
    }
    if fb == 0.0 || (fa < 0.0) == (fb < 0.0) {
        return b;
    }
    let mut side = 0;
    let mut prev = f64::NAN;
    for _ in 0..80 {
        let c = (a * fb - b * fa) / (fb - fa);
        let c = if c.is_finite() && c > a && c < b { c } else { 0.5 * (a + b) };
        let fc = g(c);
        if fc == 0.0 || (b - a) < 1e-13 || (c - prev).abs() < 1e-15 {
            return c;
        }
        prev = c;
        if (fc < 0.0) == (fb < 0.0) {
            b = c;
            fb = fc;
            if side == -1 {
                fa *= 0.5;
            }
            side = -1;
        } else {
            a = c;
            fa = fc;
            if side == 1 {
                fb *= 0.5;
            }
            side = 1;
        }
    }
    0.5 * (a + b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_roots_of_smooth_functions_to_round_off() {
        for (g, root) in [
            (Box::new(|t: f64| t - 0.3) as Box<dyn Fn(f64) -> f64>, 0.3),
            (Box::new(|t: f64| t * t - 0.5), 0.5f64.sqrt()),
            (Box::new(|t: f64| (10.0 * t).exp() - 2.0), 2f64.ln() / 10.0),
            (Box::new(|t: f64| 1.0 - (t - 0.9).powi(2) * 100.0), 0.8),
        ] {
            let t = find_root(&g);
            assert!((t - root).abs() < 1e-12, "{t} against {root}");
        }
    }

    #[test]
    fn endpoints_and_brackets_without_a_sign_change() {
        assert_eq!(find_root(|t| t), 0.0);
        assert_eq!(find_root(|t| t - 1.0), 1.0);
        assert_eq!(find_root(|t| t + 1.0), 1.0);
    }

    #[test]
    fn a_step_function_converges_to_its_jump() {
        let t = find_root(|t| if t < 0.25 { -1.0 } else { 1.0 });
        assert!((t - 0.25).abs() < 1e-12, "{t}");
    }
}
