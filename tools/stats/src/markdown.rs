//! The tables a `report.md` shows (GitHub-flavoured Markdown, readable as plain text too).
use std::fmt::Write;

use crate::{Analysis, Paired, WilcoxonMethod};

/// A p-value with four significant digits, small ones in scientific notation; `n/a` where it is
/// undefined.
fn p_value(p: Option<f64>) -> String {
    match p {
        None => "n/a".to_owned(),
        Some(p) if p != 0.0 && p < 1e-4 => format!("{p:.3e}"),
        Some(p) => format!("{p:.4}"),
    }
}

fn number(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.3}")
    } else {
        "n/a".to_owned()
    }
}

impl Analysis {
    /// The per-method table, then [`Analysis::tests_markdown`].
    pub fn to_markdown(&self) -> String {
        let mut out = self.methods_markdown();
        out.push('\n');
        out.push_str(&self.tests_markdown());
        out
    }

    /// The per-method table: n, mean, 95 % confidence interval, median.
    pub fn methods_markdown(&self) -> String {
        let mut out = String::new();
        out.push_str("| method | n | mean | 95% CI | median |\n|---|---:|---:|---:|---:|\n");
        for m in &self.methods {
            let s = &m.summary;
            let _ = writeln!(
                out,
                "| {} | {} | {} | [{}, {}] | {} |",
                m.method,
                s.n,
                number(s.mean),
                number(s.ci95[0]),
                number(s.ci95[1]),
                number(s.median)
            );
        }
        out
    }

    /// Mann–Whitney U per pair, then (three or more methods) Kruskal–Wallis and Conover's post
    /// hoc test.
    pub fn tests_markdown(&self) -> String {
        let mut out = String::new();
        out.push_str(
            "Mann–Whitney U (U of a; p one-sided for \"a greater than b\", and two-sided):\n\n\
             | a | b | U | p (a > b) | p (two-sided) | method |\n|---|---|---:|---:|---:|---|\n",
        );
        for r in &self.mann_whitney {
            let _ = writeln!(
                out,
                "| {} | {} | {} | {} | {} | {} |",
                r.a,
                r.b,
                r.u,
                p_value(Some(r.p_greater)),
                p_value(Some(r.p_two_sided)),
                if r.exact { "exact" } else { "normal" }
            );
        }
        if let Some(k) = &self.kruskal {
            let h = k.h.map_or_else(|| "n/a".to_owned(), number);
            let _ = writeln!(
                out,
                "\nKruskal–Wallis (tie-corrected): H = {h}, df = {}, p = {}",
                self.methods.len() - 1,
                p_value(k.p)
            );
        }
        if let Some(rows) = &self.conover {
            out.push_str(
                "\nConover post hoc (two-sided):\n\n| a | b | p | p (Holm) |\n|---|---|---:|---:|\n",
            );
            for r in rows {
                let _ = writeln!(
                    out,
                    "| {} | {} | {} | {} |",
                    r.a,
                    r.b,
                    p_value(r.p),
                    p_value(r.p_holm)
                );
            }
        }
        out
    }
}

impl Paired {
    /// Wilcoxon signed-rank per pair, then (three or more methods) Friedman's test.
    pub fn to_markdown(&self) -> String {
        let mut out = format!(
            "Wilcoxon signed-rank, paired by scene ({} scenes; differences a − b, zeros \
             dropped):\n\n| a | b | W | R+ | p (two-sided) | method |\n|---|---|---:|---:|---:|---|\n",
            self.scenes
        );
        for r in &self.wilcoxon {
            let method = match r.method {
                WilcoxonMethod::Exact => "exact",
                WilcoxonMethod::Permutation => "permutation",
                WilcoxonMethod::Asymptotic => "normal",
            };
            let _ = writeln!(
                out,
                "| {} | {} | {} | {} | {} | {method} |",
                r.a,
                r.b,
                r.statistic,
                r.r_plus,
                p_value(r.p)
            );
        }
        if let Some(f) = &self.friedman {
            let statistic = f.statistic.map_or_else(|| "n/a".to_owned(), number);
            let _ = writeln!(
                out,
                "\nFriedman (tie-corrected): chi-square = {statistic}, p = {}",
                p_value(f.p)
            );
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use crate::{Group, analyze, paired};

    fn groups() -> Vec<Group> {
        [
            ("a", [1.0, 2.0, 3.0]),
            ("b", [2.0, 4.0, 6.0]),
            ("c", [9.0, 8.0, 7.0]),
        ]
        .into_iter()
        .map(|(m, v)| Group {
            method: m.to_owned(),
            values: v.to_vec(),
        })
        .collect()
    }

    #[test]
    fn the_analysis_table_has_a_row_per_method_and_pair() {
        let md = analyze(&groups()).unwrap().to_markdown();
        assert!(
            md.contains("| a | 3 | 2.000 | [-0.484, 4.484] | 2.000 |"),
            "{md}"
        );
        assert!(
            md.contains("| a | b | 1.5 | 0.9394 | 0.2683 | normal |"),
            "{md}"
        );
        assert!(
            md.contains("| a | c | 0 | 1.0000 | 0.1000 | exact |"),
            "{md}"
        );
        assert!(md.contains("Kruskal–Wallis (tie-corrected): H = "), "{md}");
        assert_eq!(md.matches("\n| b | c |").count(), 2, "{md}");
    }

    #[test]
    fn the_paired_table_names_each_pair_and_friedman() {
        let md = paired(&groups()).unwrap().to_markdown();
        assert!(md.contains("(3 scenes;"), "{md}");
        assert!(md.contains("| a | c | 0 | 0 | 0.2500 | exact |"), "{md}");
        assert!(
            md.contains("Friedman (tie-corrected): chi-square = "),
            "{md}"
        );
    }
}
