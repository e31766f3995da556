//! Filtering a localization table by an expression over its columns.
//!
//! ```text
//! expr   := or
//! or     := and ("or" and)*
//! and    := not ("and" not)*
//! not    := "not" not | cmp
//! cmp    := atom (("<" | "<=" | ">" | ">=" | "==" | "!=") atom)?
//! atom   := number | column | "(" expr ")" | "-" atom
//! column := a header name without its unit (`uncertainty`, `intensity`,
//!           `x`, `frame`, …) or the whole name in quotes ("x [nm]")
//! ```
//!
//! A comparison is 1 or 0; `and`/`or`/`not` treat non-zero as true. A row
//! is kept when the expression is true; a NaN (a 2-D table's `z`) compares
//! false. `converged` is 1 for trusted fits (status 0 or 1). `frame` is
//! 1-based, as in the table. A top-level chain `a and b and c` also tells
//! how many rows each condition removes.

use smlm_core::Localization;

use crate::PostError;

/// The columns an expression can name: (short name, header, value).
type Getter = fn(&Localization) -> f64;
const COLUMNS: &[(&str, &str, Getter)] = &[
    ("frame", "frame", |l| (l.frame + 1) as f64),
    ("x", "x [nm]", |l| l.x_nm),
    ("y", "y [nm]", |l| l.y_nm),
    ("z", "z [nm]", |l| l.z_nm),
    ("sigma", "sigma [nm]", |l| l.sigma_nm),
    ("intensity", "intensity [photon]", |l| l.photons),
    ("offset", "offset [photon]", |l| l.background),
    ("bkgstd", "bkgstd [photon]", |l| l.bkgstd),
    ("uncertainty", "uncertainty_xy [nm]", |l| l.uncertainty_nm()),
    // The header's own name without its unit, as for every other column.
    ("uncertainty_xy", "uncertainty_xy [nm]", |l| l.uncertainty_nm()),
    ("uncertainty_x", "uncertainty_x [nm]", |l| l.unc_x_nm),
    ("uncertainty_y", "uncertainty_y [nm]", |l| l.unc_y_nm),
    ("uncertainty_z", "uncertainty_z [nm]", |l| l.unc_z_nm),
    ("crlb_x", "crlb_x [nm]", |l| l.crlb_x_nm),
    ("crlb_y", "crlb_y [nm]", |l| l.crlb_y_nm),
    ("crlb_z", "crlb_z [nm]", |l| l.crlb_z_nm),
    ("intensity_err", "intensity_err [photon]", |l| l.unc_photons),
    ("snr", "snr", |l| l.snr),
    ("chi2", "chi2", |l| l.chi2),
    ("dof", "dof", |l| l.dof as f64),
    ("iterations", "iterations", |l| l.iterations as f64),
    ("status", "status", |l| l.status.code() as f64),
    ("saturated_px", "saturated_px", |l| l.saturated_px as f64),
    ("converged", "converged", |l| f64::from(u8::from(l.status.trusted()))),
    ("group_size", "group_size", |l| l.group_size as f64),
];

/// A parsed expression.
#[derive(Debug, Clone, PartialEq)]
pub enum Expr {
    Num(f64),
    Col(usize),
    Neg(Box<Expr>),
    Not(Box<Expr>),
    And(Box<Expr>, Box<Expr>),
    Or(Box<Expr>, Box<Expr>),
    Cmp(Box<Expr>, Op, Box<Expr>),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Op {
    Lt,
    Le,
    Gt,
    Ge,
    Eq,
    Ne,
}

impl Expr {
    /// The value on a row (comparisons and logic give 1 or 0).
    pub fn eval(&self, l: &Localization) -> f64 {
        let b = |v: bool| f64::from(u8::from(v));
        match self {
            Expr::Num(v) => *v,
            Expr::Col(i) => (COLUMNS[*i].2)(l),
            Expr::Neg(e) => -e.eval(l),
            Expr::Not(e) => b(!truthy(e.eval(l))),
            Expr::And(a, c) => b(truthy(a.eval(l)) && truthy(c.eval(l))),
            Expr::Or(a, c) => b(truthy(a.eval(l)) || truthy(c.eval(l))),
            Expr::Cmp(a, op, c) => {
                let (x, y) = (a.eval(l), c.eval(l));
                b(match op {
                    Op::Lt => x < y,
                    Op::Le => x <= y,
                    Op::Gt => x > y,
                    Op::Ge => x >= y,
                    Op::Eq => x == y,
                    Op::Ne => x != y && !x.is_nan() && !y.is_nan(),
                })
            }
        }
    }

    /// Whether the row is kept.
    pub fn keeps(&self, l: &Localization) -> bool {
        truthy(self.eval(l))
    }

    /// The conditions of a top-level `and` chain, in order (the whole
    /// expression if it is not one).
    pub fn conjuncts(&self) -> Vec<&Expr> {
        match self {
            Expr::And(a, b) => {
                let mut v = a.conjuncts();
                v.extend(b.conjuncts());
                v
            }
            e => vec![e],
        }
    }
}

fn truthy(v: f64) -> bool {
    v != 0.0 && !v.is_nan()
}

/// The column names an expression may use, for error messages.
pub fn column_names() -> String {
    COLUMNS.iter().map(|c| c.0).collect::<Vec<_>>().join(", ")
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Num(f64),
    Ident(String),
    Quoted(String),
    Op(&'static str),
    LParen,
    RParen,
}

fn lex(src: &str) -> Result<Vec<(usize, Tok)>, PostError> {
    let bad = |m: String| PostError::Invalid(format!("--where: {m}"));
    let b = src.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let c = b[i] as char;
        if c.is_whitespace() {
            i += 1;
        } else if c == '(' || c == ')' {
            out.push((i, if c == '(' { Tok::LParen } else { Tok::RParen }));
            i += 1;
        } else if c == '"' || c == '\'' {
            let end = src[i + 1..]
                .find(c)
                .ok_or_else(|| bad(format!("the quote at character {} is not closed", i + 1)))?;
            out.push((i, Tok::Quoted(src[i + 1..i + 1 + end].to_string())));
            i += end + 2;
        } else if c.is_ascii_digit() || (c == '.' && b.get(i + 1).is_some_and(|d| d.is_ascii_digit())) {
            let s = i;
            while i < b.len()
                && (b[i].is_ascii_alphanumeric()
                    || b[i] == b'.'
                    || ((b[i] == b'-' || b[i] == b'+') && (b[i - 1] == b'e' || b[i - 1] == b'E')))
            {
                i += 1;
            }
            let v: f64 = src[s..i]
                .parse()
                .map_err(|_| bad(format!("\"{}\" is not a number", &src[s..i])))?;
            out.push((s, Tok::Num(v)));
        } else if c.is_alphabetic() || c == '_' {
            let s = i;
            while i < b.len() && ((b[i] as char).is_alphanumeric() || b[i] == b'_') {
                i += 1;
            }
            out.push((s, Tok::Ident(src[s..i].to_string())));
        } else {
            let two = src.get(i..i + 2).unwrap_or("");
            let op = ["<=", ">=", "==", "!="].into_iter().find(|o| *o == two);
            match (op, c) {
                (Some(o), _) => {
                    out.push((i, Tok::Op(o)));
                    i += 2;
                }
                (None, '<') | (None, '>') | (None, '-') => {
                    out.push((
                        i,
                        Tok::Op(if c == '<' {
                            "<"
                        } else if c == '>' {
                            ">"
                        } else {
                            "-"
                        }),
                    ));
                    i += 1;
                }
                (None, '=') => return Err(bad(format!("use == to compare (character {})", i + 1))),
                _ => return Err(bad(format!("unexpected '{c}' at character {}", i + 1))),
            }
        }
    }
    Ok(out)
}

struct Parser {
    toks: Vec<(usize, Tok)>,
    pos: usize,
}

impl Parser {
    fn peek(&self) -> Option<&Tok> {
        self.toks.get(self.pos).map(|t| &t.1)
    }
    fn word(&self, w: &str) -> bool {
        matches!(self.peek(), Some(Tok::Ident(s)) if s.eq_ignore_ascii_case(w))
    }
    fn err(&self, m: &str) -> PostError {
        let at = self
            .toks
            .get(self.pos)
            .map_or("the end".to_string(), |t| format!("character {}", t.0 + 1));
        PostError::Invalid(format!("--where: {m} at {at}"))
    }
    fn or(&mut self) -> Result<Expr, PostError> {
        let mut e = self.and()?;
        while self.word("or") {
            self.pos += 1;
            e = Expr::Or(Box::new(e), Box::new(self.and()?));
        }
        Ok(e)
    }
    fn and(&mut self) -> Result<Expr, PostError> {
        let mut e = self.not()?;
        while self.word("and") {
            self.pos += 1;
            e = Expr::And(Box::new(e), Box::new(self.not()?));
        }
        Ok(e)
    }
    fn not(&mut self) -> Result<Expr, PostError> {
        if self.word("not") {
            self.pos += 1;
            return Ok(Expr::Not(Box::new(self.not()?)));
        }
        self.cmp()
    }
    fn cmp(&mut self) -> Result<Expr, PostError> {
        let a = self.atom()?;
        let op = match self.peek() {
            Some(Tok::Op("<")) => Op::Lt,
            Some(Tok::Op("<=")) => Op::Le,
            Some(Tok::Op(">")) => Op::Gt,
            Some(Tok::Op(">=")) => Op::Ge,
            Some(Tok::Op("==")) => Op::Eq,
            Some(Tok::Op("!=")) => Op::Ne,
            _ => return Ok(a),
        };
        self.pos += 1;
        Ok(Expr::Cmp(Box::new(a), op, Box::new(self.atom()?)))
    }
    fn atom(&mut self) -> Result<Expr, PostError> {
        let t = self
            .peek()
            .cloned()
            .ok_or_else(|| self.err("expected a column or a number"))?;
        self.pos += 1;
        match t {
            Tok::Num(v) => Ok(Expr::Num(v)),
            Tok::Op("-") => Ok(Expr::Neg(Box::new(self.atom()?))),
            Tok::LParen => {
                let e = self.or()?;
                if self.peek() != Some(&Tok::RParen) {
                    return Err(self.err("expected ')'"));
                }
                self.pos += 1;
                Ok(e)
            }
            Tok::Ident(name) | Tok::Quoted(name) => {
                let i = COLUMNS
                    .iter()
                    .position(|c| c.0.eq_ignore_ascii_case(&name) || c.1.eq_ignore_ascii_case(&name))
                    .ok_or_else(|| {
                        PostError::Invalid(format!(
                            "--where: no column \"{name}\" (the columns: {})",
                            column_names()
                        ))
                    })?;
                Ok(Expr::Col(i))
            }
            _ => {
                self.pos -= 1;
                Err(self.err("expected a column or a number"))
            }
        }
    }
}

/// Parses an expression (see the module's grammar).
pub fn parse(src: &str) -> Result<Expr, PostError> {
    let toks = lex(src)?;
    if toks.is_empty() {
        return Err(PostError::Invalid("--where: the expression is empty".into()));
    }
    let mut p = Parser { toks, pos: 0 };
    let e = p.or()?;
    if p.pos < p.toks.len() {
        return Err(p.err("unexpected text"));
    }
    Ok(e)
}

/// Keeps the rows for which `expr` is true; returns them and, for each
/// condition of a top-level `and` chain, how many rows it alone removed of
/// those the conditions before it kept.
pub fn apply(locs: &[Localization], expr: &Expr) -> (Vec<Localization>, Vec<usize>) {
    let conds = expr.conjuncts();
    let mut removed = vec![0; conds.len()];
    let mut kept = Vec::new();
    'row: for l in locs {
        for (k, c) in conds.iter().enumerate() {
            if !c.keeps(l) {
                removed[k] += 1;
                continue 'row;
            }
        }
        kept.push(*l);
    }
    (kept, removed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use smlm_core::LocStatus;

    fn loc(unc: f64, photons: f64, status: LocStatus) -> Localization {
        Localization {
            unc_x_nm: unc,
            unc_y_nm: unc,
            photons,
            status,
            z_nm: f64::NAN,
            ..Localization::default()
        }
    }

    #[test]
    fn the_issue_example_keeps_what_it_says() {
        let e = parse("uncertainty < 20 and intensity > 300 and converged == 1").unwrap();
        let locs = [
            loc(10.0, 500.0, LocStatus::Ok),
            loc(25.0, 500.0, LocStatus::Ok),
            loc(10.0, 200.0, LocStatus::Saturated),
            loc(10.0, 400.0, LocStatus::MaxIterations),
            loc(5.0, 1000.0, LocStatus::Saturated),
        ];
        let (kept, removed) = apply(&locs, &e);
        assert_eq!(kept.len(), 2);
        assert_eq!(removed, [1, 1, 1]);
    }

    #[test]
    fn precedence_quotes_negatives_and_nan() {
        let l = Localization {
            x_nm: -5.0,
            y_nm: 3.0,
            z_nm: f64::NAN,
            frame: 9,
            ..Localization::default()
        };
        let t = |s: &str| parse(s).unwrap().keeps(&l);
        assert!(t("x < 0 or y > 100 and y < 0"));
        assert!(!t("(x < 0 or y > 100) and y < 0"));
        assert!(t("not x > 0"));
        assert!(t("\"x [nm]\" == -5"));
        assert!(t("frame == 10"), "frame is 1-based");
        assert!(!t("z > -1e9") && !t("z < 1e9") && !t("z != 0"), "NaN compares false");
        assert!(t("x >= -5.0e0 and x <= -5"));
    }

    #[test]
    fn errors_are_one_line_and_name_the_problem() {
        for (src, want) in [
            ("uncertainy < 20", "no column \"uncertainy\" (the columns: frame, x,"),
            ("x = 3", "use =="),
            ("x < ", "expected a column or a number at the end"),
            ("(x < 3", "expected ')'"),
            ("x < 3 y", "unexpected text at character 7"),
            ("x < 3 $", "unexpected '$'"),
            ("", "empty"),
            ("\"x [nm] < 3", "not closed"),
        ] {
            let e = parse(src).unwrap_err().to_string();
            assert!(e.contains(want) && e.lines().count() == 1, "{src}: {e}");
        }
    }
}
