"""cathsense.io"""
