"""``powerctl data``: conversions of measured data files into the forms the commands accept."""
