"""The operator's view: a local web server and page showing a site live (``sitepose view``)."""
