//! The one renderer of the supervisor's tables: the same cells as a markdown table (report.md,
//! bench.md, compare.md, campaign.md, counterfactual.md) and, for the columns the terminal
//! shows, as aligned columns of text.

/// A column: its markdown header and alignment, and its terminal header, width and side if
/// the terminal shows it.
pub(crate) struct Column {
    markdown: String,
    markdown_right: bool,
    text: Option<(&'static str, usize, Side)>,
}

/// Which side a terminal column's cells are padded to.
#[derive(Clone, Copy)]
enum Side {
    Left,
    Right,
}

impl Column {
    /// A column of the markdown table only, under `header`.
    pub(crate) fn markdown(header: impl Into<String>) -> Self {
        Column {
            markdown: header.into(),
            markdown_right: false,
            text: None,
        }
    }

    /// The same with its markdown cells right-aligned (`---:`).
    pub(crate) fn right(mut self) -> Self {
        self.markdown_right = true;
        self
    }

    /// Shown on the terminal too, under `header`, right-aligned to `width` characters.
    pub(crate) fn text(mut self, header: &'static str, width: usize) -> Self {
        self.text = Some((header, width, Side::Right));
        self
    }

    /// Shown on the terminal too, under `header`, left-aligned to `width` characters.
    pub(crate) fn text_left(mut self, header: &'static str, width: usize) -> Self {
        self.text = Some((header, width, Side::Left));
        self
    }
}

/// A row: its cells, and other cells where the terminal shows the row otherwise.
struct Row {
    cells: Vec<String>,
    text: Option<Vec<String>>,
}

/// A table of [`Column`]s and rows of cells.
pub(crate) struct Table {
    columns: Vec<Column>,
    rows: Vec<Row>,
}

impl Table {
    /// A table with these columns and no rows yet.
    pub(crate) fn new(columns: Vec<Column>) -> Self {
        Table {
            columns,
            rows: Vec::new(),
        }
    }

    /// Adds a row, one cell per column.
    pub(crate) fn row<S: Into<String>>(&mut self, cells: impl IntoIterator<Item = S>) {
        self.rows.push(Row {
            cells: cells.into_iter().map(Into::into).collect(),
            text: None,
        });
    }

    /// Adds a row that the terminal shows as `text` instead (fewer cells end the line early).
    pub(crate) fn row_shown_as<S: Into<String>, T: Into<String>>(
        &mut self,
        cells: impl IntoIterator<Item = S>,
        text: impl IntoIterator<Item = T>,
    ) {
        self.rows.push(Row {
            cells: cells.into_iter().map(Into::into).collect(),
            text: Some(text.into_iter().map(Into::into).collect()),
        });
    }

    /// The terminal's lines: the columns it shows, each padded to its width, one space apart.
    pub(crate) fn text(&self) -> String {
        let line = |cells: &mut dyn Iterator<Item = &str>| {
            let shown = self.columns.iter().zip(cells).filter_map(|(c, cell)| {
                c.text.map(|(_, width, side)| match side {
                    Side::Left => format!("{cell:<width$}"),
                    Side::Right => format!("{cell:>width$}"),
                })
            });
            shown.collect::<Vec<_>>().join(" ") + "\n"
        };
        let mut out = line(&mut self.columns.iter().map(|c| c.text.map_or("", |t| t.0)));
        for row in &self.rows {
            let cells = row.text.as_ref().unwrap_or(&row.cells);
            out += &line(&mut cells.iter().map(String::as_str));
        }
        out
    }

    /// The markdown table: the header, the alignment row and a line per row (an empty cell is
    /// `| |`; a `|` in a cell, `peak |e|` say, is escaped so that it does not end the cell).
    pub(crate) fn markdown(&self) -> String {
        let line = |cells: &mut dyn Iterator<Item = &str>| {
            let mut out = String::from("|");
            for cell in cells {
                out += &if cell.is_empty() {
                    " |".to_string()
                } else {
                    format!(" {} |", cell.replace('|', "\\|"))
                };
            }
            out + "\n"
        };
        let mut out = line(&mut self.columns.iter().map(|c| c.markdown.as_str()));
        out += "|";
        for c in &self.columns {
            out += if c.markdown_right { "---:|" } else { "---|" };
        }
        out += "\n";
        for row in &self.rows {
            out += &line(&mut row.cells.iter().map(String::as_str));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_both_forms_from_the_same_cells() {
        let mut t = Table::new(vec![
            Column::markdown("").text_left("name", 6),
            Column::markdown("n").right().text("n", 3),
            Column::markdown("note"),
        ]);
        t.row(["a", "1", "x"]);
        t.row_shown_as(["b", "0", ""], ["b", "-"]);
        assert_eq!(t.text(), "name     n\na        1\nb        -\n");
        assert_eq!(
            t.markdown(),
            "| | n | note |\n|---|---:|---|\n| a | 1 | x |\n| b | 0 | |\n"
        );
        let mut t = Table::new(vec![Column::markdown("what |e| is")]);
        t.row(["peak |e| 0.1"]);
        assert_eq!(
            t.markdown(),
            "| what \\|e\\| is |\n|---|\n| peak \\|e\\| 0.1 |\n"
        );
    }
}
