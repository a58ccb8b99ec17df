//! Reading and writing take series as Parquet.
