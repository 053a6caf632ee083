"""cathsense.registration"""
