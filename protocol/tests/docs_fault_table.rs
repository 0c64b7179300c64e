//! `docs/protocol.md` lists the fault codes twice: in the `fault` row of the Telemetry table
//! (`0 none, 1 control law, ...`: each code with its [`Fault::description`]) and in the code
//! column of "Faults the controller detects" (`3 `PEER_TIMEOUT``: each non-zero code once,
//! with its [`Fault::const_name`]). Both must say what [`Fault::ALL`] says; these tests fail,
//! naming the difference, when a fault is added, renumbered or renamed in one place only.

use rtarm_protocol::Fault;
use std::fs;
use std::path::PathBuf;

const DOC: &str = "docs/protocol.md";

fn doc() -> String {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../docs/protocol.md");
    fs::read_to_string(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()))
}

#[test]
fn telemetry_fault_row_lists_the_faults() {
    let problems = telemetry_fault_row_problems(&doc());
    assert!(
        problems.is_empty(),
        "the `fault` row of the Telemetry table in {DOC} is not what rtarm_protocol::Fault \
         says:\n  {}\nIt must be exactly:\n  {}",
        problems.join("\n  "),
        expected_fault_row()
    );
}

#[test]
fn fault_table_has_every_fault_once() {
    let problems = fault_table_problems(&doc());
    assert!(
        problems.is_empty(),
        "the code column of \"Faults the controller detects\" in {DOC} is not what \
         rtarm_protocol::Fault says (each non-zero code once, as `N `CONST_NAME``):\n  {}",
        problems.join("\n  ")
    );
}

/// The checks themselves catch a renamed, a missing and a doubled fault.
#[test]
fn the_checks_notice_a_difference() {
    let doc = doc();
    let last = Fault::ALL[Fault::ALL.len() - 1];
    let entry = format!("{} {}", last.code(), last.description());
    let row = expected_fault_row();
    let renamed = doc.replacen(&row, &format!("{row}s"), 1);
    let problems = telemetry_fault_row_problems(&renamed);
    assert!(
        problems.iter().any(|p| p.contains(&format!("{entry}s"))),
        "{problems:?}"
    );

    let cell = format!("| {} `{}` |", last.code(), last.const_name());
    let dropped: String = doc
        .lines()
        .filter(|l| !l.contains(&cell))
        .flat_map(|l| [l, "\n"])
        .collect();
    let problems = fault_table_problems(&dropped);
    assert!(
        problems
            .iter()
            .any(|p| p.contains(&format!("{} is missing", last.code()))),
        "{problems:?}"
    );

    let doubled = doc.replacen(
        &format!(
            "| {} `{}` |",
            Fault::ControlLaw.code(),
            Fault::ControlLaw.const_name()
        ),
        &cell,
        1,
    );
    let problems = fault_table_problems(&doubled);
    assert!(
        problems.iter().any(|p| p.contains("2 rows")),
        "{problems:?}"
    );
}

/// `["0 none", "1 control law", ...]`.
fn expected_entries() -> Vec<String> {
    Fault::ALL
        .iter()
        .map(|f| format!("{} {}", f.code(), f.description()))
        .collect()
}

/// `0 none, 1 control law, ...`.
fn expected_fault_row() -> String {
    expected_entries().join(", ")
}

fn telemetry_fault_row_problems(doc: &str) -> Vec<String> {
    let table = match table_after(doc, "**Telemetry**") {
        Ok(t) => t,
        Err(e) => return vec![e],
    };
    let (Some(field), Some(meaning)) = (column(&table, "field"), column(&table, "meaning")) else {
        return vec!["the Telemetry table has no `field` and `meaning` columns".into()];
    };
    let rows: Vec<&Vec<String>> = table
        .rows
        .iter()
        .filter(|r| r[field] == "`fault`")
        .collect();
    let [row] = rows[..] else {
        return vec![format!(
            "the Telemetry table has {} `fault` rows, not 1",
            rows.len()
        )];
    };
    let listed = split_entries(&row[meaning]);
    let expected = expected_entries();
    let mut problems = Vec::new();
    for i in 0..listed.len().max(expected.len()) {
        match (listed.get(i), expected.get(i)) {
            (Some(l), Some(e)) if l == e => {}
            (Some(l), Some(e)) => problems.push(format!(
                "entry {}: the docs say {l:?}, Fault says {e:?}",
                i + 1
            )),
            (Some(l), None) => problems.push(format!(
                "entry {}: the docs say {l:?}, Fault has no more faults",
                i + 1
            )),
            (None, Some(e)) => {
                problems.push(format!("entry {}: the docs end, Fault says {e:?}", i + 1))
            }
            (None, None) => unreachable!(),
        }
    }
    if problems.is_empty() && row[meaning] != expected_fault_row() {
        problems.push(format!(
            "the separators differ: the docs say {:?}",
            row[meaning]
        ));
    }
    problems
}

fn fault_table_problems(doc: &str) -> Vec<String> {
    let table = match table_after(doc, "### Faults the controller detects") {
        Ok(t) => t,
        Err(e) => return vec![e],
    };
    let Some(code) = column(&table, "fault code") else {
        return vec!["the fault table has no `fault code` column".into()];
    };
    let mut problems = Vec::new();
    let mut rows_of = vec![0usize; Fault::ALL.len()];
    for row in &table.rows {
        let cell = &row[code];
        let (number, name) = cell.split_once(' ').unwrap_or((cell, ""));
        let Some(fault) = number.parse().ok().and_then(Fault::from_code) else {
            problems.push(format!("{cell:?} does not start with the code of a Fault"));
            continue;
        };
        if fault == Fault::None {
            problems.push(format!("{cell:?}: 0 is no fault, it has no row"));
            continue;
        }
        rows_of[fault.code() as usize] += 1;
        let expected = format!("`{}`", fault.const_name());
        if name != expected {
            problems.push(format!(
                "{cell:?} should be \"{} {expected}\"",
                fault.code()
            ));
        }
    }
    for fault in Fault::ALL.into_iter().filter(|&f| f != Fault::None) {
        match rows_of[fault.code() as usize] {
            1 => {}
            0 => problems.push(format!(
                "code {} is missing: add a row for `{}` ({})",
                fault.code(),
                fault.const_name(),
                fault.doc()
            )),
            n => problems.push(format!(
                "code {} `{}` has {n} rows",
                fault.code(),
                fault.const_name()
            )),
        }
    }
    problems
}

/// `0 none, 3 plant timeout (stale), ...` into its entries (an entry starts with a digit, so a
/// comma inside a description does not split it).
fn split_entries(text: &str) -> Vec<String> {
    let mut entries: Vec<String> = Vec::new();
    for piece in text.split(", ") {
        match entries.last_mut() {
            Some(last) if !piece.starts_with(|c: char| c.is_ascii_digit()) => {
                last.push_str(", ");
                last.push_str(piece);
            }
            _ => entries.push(piece.to_string()),
        }
    }
    entries
}

struct Table {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

fn column(table: &Table, name: &str) -> Option<usize> {
    table.header.iter().position(|h| h == name)
}

/// The first Markdown table after the line that starts with `marker`.
fn table_after(doc: &str, marker: &str) -> Result<Table, String> {
    let mut lines = doc.lines().skip_while(|l| !l.starts_with(marker));
    if lines.next().is_none() {
        return Err(format!("no line starts with {marker:?}"));
    }
    let mut table = lines
        .skip_while(|l| !l.starts_with('|'))
        .take_while(|l| l.starts_with('|'));
    let header = table
        .next()
        .map(cells)
        .ok_or(format!("no table after {marker:?}"))?;
    let _rule = table.next();
    let rows: Vec<Vec<String>> = table.map(cells).collect();
    if let Some(r) = rows.iter().find(|r| r.len() != header.len()) {
        return Err(format!(
            "a row after {marker:?} has {} cells, the header {}: {r:?}",
            r.len(),
            header.len()
        ));
    }
    Ok(Table { header, rows })
}

/// The cells of `| a | b \| c |`: `["a", "b \| c"]` (an escaped `\|` is no separator).
fn cells(line: &str) -> Vec<String> {
    let inner = line.trim().strip_prefix('|').unwrap_or(line);
    let inner = inner.strip_suffix('|').unwrap_or(inner);
    let mut cells = vec![String::new()];
    let mut escaped = false;
    for c in inner.chars() {
        if c == '|' && !escaped {
            cells.push(String::new());
        } else {
            cells.last_mut().unwrap().push(c);
        }
        escaped = c == '\\';
    }
    cells.iter().map(|c| c.trim().to_string()).collect()
}
