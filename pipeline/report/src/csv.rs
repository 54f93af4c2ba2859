//! The report's CSV tables: fields quoted as RFC 4180 has them, and read back the same way
//! (`make-paper diff` compares reports cell by cell).

/// A table as rows of (column, value) in file order.
pub type Rows = Vec<Vec<(String, String)>>;

/// A CSV field, quoted when it holds a comma or a quote.
pub fn field(s: &str) -> String {
    if s.contains([',', '"']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_string() }
}

/// A CSV file with a header row. Quoted fields may hold commas and doubled quotes.
pub fn parse(text: &str) -> Rows {
    let mut records: Vec<Vec<String>> = Vec::new();
    let (mut record, mut field, mut quoted) = (Vec::new(), String::new(), false);
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                field.push('"');
                chars.next();
            }
            ('"', _) => quoted = !quoted,
            (',', false) => record.push(std::mem::take(&mut field)),
            ('\n', false) => {
                record.push(std::mem::take(&mut field));
                records.push(std::mem::take(&mut record));
            }
            ('\r', false) => {}
            (c, _) => field.push(c),
        }
    }
    if !field.is_empty() || !record.is_empty() {
        record.push(field);
        records.push(record);
    }
    let mut records = records.into_iter();
    let header = records.next().unwrap_or_default();
    records.map(|r| header.iter().cloned().zip(r).collect()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_fields_may_be_quoted_with_commas_and_doubled_quotes() {
        let rows = parse("claim,verdict\r\n\"(a) faster, sooner\",\"says \"\"no\"\"\"\nb,yes\n");
        assert_eq!(rows.len(), 2);
        assert_eq!(
            rows[0],
            [
                ("claim".to_string(), "(a) faster, sooner".to_string()),
                ("verdict".to_string(), "says \"no\"".to_string())
            ]
        );
        assert_eq!(rows[1][1].1, "yes");
    }

    #[test]
    fn a_quoted_field_reads_back_as_written() {
        let value = "(b) 0.3, \"sooner\"";
        let rows = parse(&format!("claim,n\n{},1\n", field(value)));
        assert_eq!(rows[0][0].1, value);
    }
}
