"""``powerctl report``: the validation reports (Markdown + PNG), rerun from the data each time."""
